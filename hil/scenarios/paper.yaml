# The paper's section 4 scenario: w_d = [0.01 t, 0, pi], K = I, dT = 1 s, reduced mode table,
# one obstacle at (-0.3, 0.01 t - 0.1) moving +y at 0.01 m/s across the body.
name: paper
description: Paper section 4 - head on a straight line, one obstacle crossing the body
build: paper-n8
duration_s: 25
seed: 0
initial:
  w: [0.0, 0.0, 3.141592653589793]
  phi: null              # straight body along -x
trajectory: {type: paper}  # the daemon's trajectory command payload
reference: {type: paper}   # w_d used by the HIL's own head-error metric
obstacles:
  - {id: o1, p0: [-0.3, -0.1], vel: [0.0, 0.01], radius: 0.03}
mocap:
  rate_hz: 100
  latency_s: 0.0
  noise_xy_m: 0.0
  noise_theta_rad: 0.0
  dropout: 0.0
plant:
  mu: 0.8
  substep_hz: 1000
faults: []
expect:
  collisions: 0
  head_error_max_m: 0.05
  stability_violations: 0
