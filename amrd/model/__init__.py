"""The kinematic model: pure numpy, no I/O, batched over leading axes (paper §2, docs/design.md §Model, §Modes)."""
from amrd.model.kinematics import (
    axis_points,
    b_diagonal,
    constraint_matrices,
    contact_points,
    e,
    e_perp,
    joint_points,
    solve_B,
    thetas,
    wheel_points,
)
from amrd.model.modes import ModeTable, enumerate_modes, mode_table, modes_from_sets, n_rows, practical, row_mask, singularity
from amrd.model.stability import cog, hull_margin, is_stable, stability_margin

__all__ = [
    "axis_points", "b_diagonal", "constraint_matrices", "contact_points", "e", "e_perp", "joint_points",
    "solve_B", "thetas", "wheel_points", "ModeTable", "enumerate_modes", "mode_table", "modes_from_sets",
    "n_rows", "practical", "row_mask", "singularity", "cog", "hull_margin", "is_stable", "stability_margin",
]
