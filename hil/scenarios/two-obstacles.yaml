# Two obstacles crossing the body in opposite directions: one near the head, one near the tail.
name: two-obstacles
description: Paper robot on the paper's line, two obstacles crossing the body in opposite directions
build: paper-n8
duration_s: 25
seed: 0
initial:
  w: [0.0, 0.0, 3.141592653589793]
trajectory: {type: paper}
reference: {type: paper}
obstacles:
  - {id: o1, p0: [-0.3, -0.1], vel: [0.0, 0.01], radius: 0.03}
  - {id: o2, p0: [-0.9, 0.12], vel: [0.0, -0.01], radius: 0.03}
mocap:
  rate_hz: 100
  noise_xy_m: 0.0005
  noise_theta_rad: 0.002
expect:
  collisions: 0
  head_error_max_m: 0.05
