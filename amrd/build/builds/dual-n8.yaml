# The paper's geometry with both wheels of every axis driven (n_w = 16). Axes are numbered 1..n from the head.
name: dual-n8
description: Two active wheels per axis, n=8, n_w=16 (255 modes)
geometry:
  n: 8
  l: 0.088          # link half-length [m]; a link is 2 l long with its wheel axis in the middle
  r_w: 0.038        # wheel radius [m]
  tread: 0.104      # distance between the two wheels of an axis [m]
  active_wheels:    # both wheels of every axis driven
    - {axis: 1, l_w:  0.052}
    - {axis: 1, l_w: -0.052}
    - {axis: 2, l_w:  0.052}
    - {axis: 2, l_w: -0.052}
    - {axis: 3, l_w:  0.052}
    - {axis: 3, l_w: -0.052}
    - {axis: 4, l_w:  0.052}
    - {axis: 4, l_w: -0.052}
    - {axis: 5, l_w:  0.052}
    - {axis: 5, l_w: -0.052}
    - {axis: 6, l_w:  0.052}
    - {axis: 6, l_w: -0.052}
    - {axis: 7, l_w:  0.052}
    - {axis: 7, l_w: -0.052}
    - {axis: 8, l_w:  0.052}
    - {axis: 8, l_w: -0.052}
mass:
  head_kg: 0.40
  segment_kg: 0.35
  cog_offset_m: 0.0
limits:
  joint_rate: 1.5     # rad/s
  wheel_rate: 30.0    # rad/s
  joint_angle: 1.57   # rad
  pitch_transition_s: 0.15  # s, time the pitch servo takes to lift or lower an axis
control:
  rate_hz: 100
  dT: 1.0             # switching period [s]
  K: [1.0, 1.0, 1.0]
  controller: smooth
  kappa: {shape: auto, c: 1.0}   # auto: cos(2 pi t/dT) - 1 for smooth, -1 for previous
  obstacle_distance: body   # d_i from the links' centre lines, what an obstacle touches (docs/hil.md)
modes:
  table: reduced      # 'full' = every admissible mode (247 for this build)
  reduced: null       # null = all grounded + each adjacent pair of axes lifted (8 modes)
selection:
  prediction_dt: 0.125
  integrator: heun    # phi by Heun; w in closed form; J by the trapezoid rule
  phi: none
  gamma: V
  practicality:
    max_lifted: 4
    liftable: null
    max_changed: null
stability:
  enabled: true
  margin_m: 0.005
safety:
  pose_timeout_s: 0.2
  max_pose_jump_m: 0.05
  singularity_min: 0.001
can:
  interface: socketcan
  channel: can0
  bitrate: 1000000
  fd: false           # true: CAN FD, protocol 2 (firmware_protocol/amr_fd.dbc), data phase at data_bitrate
  data_bitrate: 5000000
  node_ids: null      # null = 1..n, node i drives segment i
  buses: null         # null = one bus on `channel`; several buses, each node id on exactly one, e.g.
                      # [{channel: can0, nodes: [1, 2, 3, 4]}, {channel: can1, nodes: [5, 6, 7, 8]}]
                      # (interface and bit rates from this section; docs/design.md §Several CAN buses)
  command_timeout_ticks: 10
zenoh:
  robot: amr1
  mode: peer
  connect: []
  listen: ["tcp/127.0.0.1:7447"]
  multicast_scouting: false
  telemetry_hz: 20
realtime:
  sched_fifo_priority: 0
  lock_memory: false
  freeze_gc: true
  selection_worker: process
