"""Simulation without the daemon: `amrd sim`, its inputs, obstacle paths, the figures of a run."""
