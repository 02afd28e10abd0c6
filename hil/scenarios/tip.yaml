# A statically unstable mode with the stability guard off: the paper's robot and line, a mode table of the
# all-grounded mode and one that lifts axes 1-6 (the robot would stand on axes 7 and 8 alone, its centre of
# mass far in front of them), an obstacle close to the front of the body so that the selection lifts.
# With the guard off (here) the plant tips; with the guard on (`build_overrides.stability.enabled: true`,
# as in tests/unit/hil/test_plant_tip.py) the unstable mode is refused and the robot stays up.
name: tip
description: An unstable mode with the stability guard off - the plant tips
build: paper-n8
build_overrides:
  stability: {enabled: false}
  modes: {table: reduced, reduced: [[], [1, 2, 3, 4, 5, 6]]}
  selection: {practicality: {max_lifted: 6}}
duration_s: 6
seed: 0
initial:
  w: [0.0, 0.0, 3.141592653589793]
  phi: null
trajectory: {type: paper}
reference: {type: paper}
obstacles:
  - {id: o1, p0: [-0.2, -0.08], vel: [0.0, 0.01], radius: 0.03}
plant:
  preset: xm430
expect:
  stability_violations: 0
