"""The simulated robot and its surroundings: plant, virtual nodes, mocap, faults, miswiring."""
