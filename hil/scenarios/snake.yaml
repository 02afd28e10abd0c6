# A snake: every wheel passive (snake-n8, n_w = 0). It is propelled by its joints alone, so it starts
# curved (a straight snake is singular: it cannot move along its own axis).
name: snake
description: Passive-wheel snake (snake-n8) on a straight line from a curved start, one obstacle
build: snake-n8
duration_s: 25
seed: 0
initial:
  w: [0.0, 0.0, 3.141592653589793]
  # 0.5 sin(i pi / 2.5 + 0.3), i = 0..7
  phi: [0.1478, 0.4999, 0.1612, -0.4003, -0.4086, 0.1478, 0.4999, 0.1612]
trajectory: {type: line, speed: 0.01}
reference: {type: line, speed: 0.01}
obstacles:
  - {id: o1, p0: [-0.3, -0.2], vel: [0.0, 0.01], radius: 0.03}   # clear of the curved start's wheels
expect:
  collisions: 0
  head_error_max_m: 0.05
