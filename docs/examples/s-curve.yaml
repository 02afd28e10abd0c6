# A head path from a CSV file (docs/examples/s-curve.csv, waypoints at 1.2 cm/s) past two obstacles, one
# constant-velocity and one on a timed path: `amr-hil run --scenario docs/examples/s-curve.yaml`.
name: s-curve
description: Waypoints from a CSV file, two obstacles with radii (one on a timed path)
build: paper-n8
duration_s: 25
initial:
  w: [0.0, 0.0, 3.141592653589793]
trajectory: {type: waypoints, file: s-curve.csv, speed: 0.012}
reference: null            # the head error against the trajectory itself
obstacles:
  - {id: a, radius: 0.04, p0: [-0.3, -0.25], vel: [0.0, 0.01]}
  - {id: b, radius: 0.03, path: [[0, -0.9, 0.30], [10, -0.9, 0.15], [14, -0.9, 0.15], [22, -0.8, 0.30]]}
mocap: {rate_hz: 100, latency_s: 0.01, noise_xy_m: 0.0003, noise_theta_rad: 0.003}
expect:
  collisions: 0
  head_error_max_m: 0.02
