"""One control update (the tick) and its closed-loop derivative, shared by the daemon, the simulator
and the mode selector's prediction — one batched implementation (DESIGN.md §4).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Build
from ..model.kinematics import constraint_matrices
from ..model.modes import singularity
from .cost import obstacle_terms
from .inputs import control_law, head_velocity, kappa, main_task_v


@dataclass
class StepResult:
    """Output of `control_step`, shapes with the leading batch '...'.

    u (..., m) = [phi_dot, rho_dot]; w_dot (..., 3) that the grounded constraints give for u;
    s, V, d_min, kappa (...,).
    """

    u: np.ndarray
    w_dot: np.ndarray
    s: np.ndarray
    V: np.ndarray
    d_min: np.ndarray
    kappa: np.ndarray


def control_step(build: Build, controller: str, t, t_k, w, phi, rows, w_d, wd_dot, obstacles) -> StepResult:
    """Eq (21) (smooth) or (17) (previous) at time t in the mode whose row mask is `rows`.

    w (...,3), phi (...,n), rows (...,m) bool, w_d / wd_dot (...,3), obstacles (...,k,2).
    """
    A, B = constraint_matrices(build, w, phi)
    v = main_task_v(build.K, w, w_d, wd_dot)
    V, d_min, eta = obstacle_terms(build, w, phi, obstacles)
    k = kappa(build, t, t_k, controller)
    u = control_law(build, A, B, rows, v, eta, k, controller)
    return StepResult(
        u=u,
        w_dot=head_velocity(A, B, rows, u),
        s=singularity(A, rows),
        V=V,
        d_min=d_min,
        kappa=np.broadcast_to(k, V.shape),
    )
