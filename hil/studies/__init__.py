"""Studies made of many runs: the fleet, commissioning, the performance matrix, experiments."""
