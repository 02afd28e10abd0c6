# The paper's robot (sections 4-5): n = 8, one active wheel per axis, alternating sides from axis 1 = left
# (+). Axes are numbered 1..n from the head. Values marked (paper) are the paper's; values marked (ours)
# are not in the paper and were chosen for a robot of this size (docs/build-reference.md for each key;
# `amrd sim --paper` drops the robot-safe ones: docs/design.md, Paper preset).
name: paper-n8
description: Articulated mobile robot of the paper's geometry, n=8, n_w=8 (one active wheel per axis); masses, limits and timing are ours
geometry:
  n: 8              # (paper)
  l: 0.088          # (paper) link half-length [m]; a link is 2 l long with its wheel axis in the middle
  r_w: 0.038        # (paper) wheel radius [m]
  tread: 0.104      # (ours: 2 |l_wk|, the paper gives only l_wk) distance between the two wheels of an axis [m]
  active_wheels:    # (paper) j_k (1-based) and lateral offset l_wk = +-0.052 m (+ = left of the link)
    - {axis: 1, l_w:  0.052}
    - {axis: 2, l_w: -0.052}
    - {axis: 3, l_w:  0.052}
    - {axis: 4, l_w: -0.052}
    - {axis: 5, l_w:  0.052}
    - {axis: 6, l_w: -0.052}
    - {axis: 7, l_w:  0.052}
    - {axis: 8, l_w: -0.052}
mass:               # (ours: the paper gives no masses; they set the static-stability margins)
  head_kg: 0.40
  segment_kg: 0.35
  cog_offset_m: 0.0
limits:               # (ours: the paper's simulation has no limits)
  joint_rate: 1.5     # rad/s
  wheel_rate: 30.0    # rad/s
  joint_angle: 1.57   # rad
  pitch_transition_s: 0.15  # s, time the pitch servo takes to lift or lower an axis (the paper's switch at once)
control:
  rate_hz: 100        # (ours)
  dT: 1.0             # (paper, section 4; section 5 uses 2 s) switching period [s]
  K: [1.0, 1.0, 1.0]  # (paper) K = I
  controller: smooth  # (paper: eq 21; previous = eq 17)
  kappa: {shape: auto, c: 1.0}   # (paper) auto: cos(2 pi t/dT) - 1 for smooth, -1 for previous
  obstacle_distance: axis   # (paper) d_i from the wheel-axis points, eq (29); body: from the links
modes:
  table: reduced      # (paper, Fig 10 and section 5) 'full' = every admissible mode (247 = N_m of eq 25; Figs 7/8)
  reduced: null       # (paper, Fig 9) null = all grounded + each adjacent pair of axes lifted (8 modes)
selection:
  prediction_dt: 0.125   # (ours) the paper does not give its prediction step
  integrator: heun    # (ours) phi by Heun; w in closed form; J by the trapezoid rule
  phi: none           # (paper, eq 30) varphi = 0
  gamma: V            # (paper, eq 30) Gamma = V
  practicality:
    max_lifted: 4     # (ours, cf. the paper's section 4.3 on lifting many adjacent axes; the paper's limit is n - 2)
    liftable: null
    max_changed: null
stability:
  enabled: true       # (paper: static stability in the selection, all grounded when unstable)
  margin_m: 0.005     # (ours; the paper's constraint is margin > 0; selection_cushion_m 0.003 by default)
safety:               # (ours, as can, zenoh and realtime below: the robot's guards and wiring)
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
