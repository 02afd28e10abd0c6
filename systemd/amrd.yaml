# Example robot config for the service: /etc/amrd/paper-n8.yaml (AMRD_BUILD in amrd.service) (the paper's robot on can0).
# Every key is validated at start-up; an unknown key is an error naming it.
name: paper-n8
description: The paper's robot (n=8, one active wheel per axis) on can0
geometry:
  n: 8
  l: 0.088
  r_w: 0.038
  tread: 0.104
  active_wheels:
    - {axis: 1, l_w:  0.052}
    - {axis: 2, l_w: -0.052}
    - {axis: 3, l_w:  0.052}
    - {axis: 4, l_w: -0.052}
    - {axis: 5, l_w:  0.052}
    - {axis: 6, l_w: -0.052}
    - {axis: 7, l_w:  0.052}
    - {axis: 8, l_w: -0.052}
mass: {head_kg: 0.40, segment_kg: 0.35, cog_offset_m: 0.0}
limits: {joint_rate: 1.5, wheel_rate: 30.0, joint_angle: 1.57}
control: {rate_hz: 100, dT: 1.0, K: [1.0, 1.0, 1.0], controller: smooth}
modes: {table: reduced}
selection:
  practicality: {max_lifted: 4}
safety:
  pose_timeout_s: 0.2
  max_pose_jump_m: 0.05
  max_pose_jump_rad: 0.5
  singularity_min: 0.001
  feedback_timeout_s: 0.1
  heartbeat_timeout_s: 0.5
can:
  interface: socketcan
  channel: can0
  bitrate: 1000000     # set on the link by 80-can0.network; informative for socketcan
  trace: null          # e.g. /var/log/amrd/can.blf
zenoh:
  robot: amr1
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  multicast_scouting: false
  config_file: /etc/amrd/zenoh-robot.json5   # authentication + access control (docs/zenoh-security.md)
  telemetry_hz: 20
realtime:
  sched_fifo_priority: 80
  lock_memory: true
  cpu_affinity: [1]
  freeze_gc: true
  selection_worker: process
  selection_lead_s: 0.2
