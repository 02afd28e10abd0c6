# The paper's section 5 experiment: w_d = [0.01 t, 0, pi], K = I, dT = 2 s, reduced mode table,
# kappa = cos(2 pi t / dT) - 1 (smooth) or -1 (previous: `--controller previous`, or `--compare`); w and the
# obstacle measured by a motion-capture system; the obstacle pushed by a person towards the body.
name: experiment
description: Paper section 5 - dT = 2 s, a person pushing an obstacle at the body, a real mocap's timing
build: paper-n8
build_overrides:
  control: {dT: 2.0}
duration_s: 30
seed: 0
initial:
  w: [0.0, 0.0, 3.141592653589793]
  phi: null
trajectory: {type: paper}
reference: {type: paper}
obstacles:
  # a person holding the obstacle on a stick: moves of 3-12 cm at 2-6 cm/s towards the middle of the body,
  # pauses of 0.3-2 s, partial retreats, a hold at the closest point, then back and again (seeded)
  - id: stick
    radius: 0.03
    operator:
      start: [-0.45, -0.40]
      target: [-0.45, 0.0]
      closest_m: 0.0
      speed: [0.02, 0.06]
      retreat_speed: [0.03, 0.08]
      move_m: [0.03, 0.12]
      hesitate_s: [0.3, 2.0]
      retreat_p: 0.3
      retreat_m: [0.02, 0.08]
      hold_s: [1.0, 3.0]
      t_start: 1.0
mocap:
  # an optical tracker: 100 Hz, 10 ms latency with 2 ms jitter, sub-mm noise, occasional marker
  # dropouts of a few frames (mean 3 samples, far below safety.pose_timeout_s)
  rate_hz: 100
  latency_s: 0.010
  latency_jitter_s: 0.002
  noise_xy_m: 0.0003
  noise_theta_rad: 0.003
  dropout: 0.01
  dropout_frames: 3
  obstacle_noise_m: 0.0005
plant:
  mu: 0.8
  substep_hz: 1000
faults: []
expect:
  collisions: 0
  head_error_max_m: 0.05
  stability_violations: 0
