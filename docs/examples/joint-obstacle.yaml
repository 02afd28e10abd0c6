# An obstacle of radius 5 cm that keeps pace with the head (w_d = [0.01 t, 0, pi]) and walks at 3 cm/s onto
# the joint of links 2 and 3, between two axis points: where the axis distance of eq (29) is the largest
# overestimate of the distance to the body. `amrd sim --obstacles docs/examples/joint-obstacle.yaml`.
obstacles:
  - {id: joint, radius: 0.05, p0: [-0.44, -0.3], vel: [0.01, 0.03]}
