"""One control update (the tick) and its closed-loop derivative, shared by the daemon, the simulator
and the mode selector's prediction — one batched implementation (DESIGN.md §4).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Build
from ..model.kinematics import constraint_matrices_f, frame
from ..model.modes import gram, singularity_from_gram
from ..model.stability import stability_margin_f
from .cost import obstacle_terms_f
from .inputs import control_law_w, kappa, main_task_v


@dataclass
class StepResult:
    """Output of `control_step`, shapes with the leading batch '...'.

    u (..., m) = [phi_dot, rho_dot]; w_dot (..., 3) that the grounded constraints give for u;
    s, V, d_min, kappa (...,); margin (...,) the static-stability margin of the input pose in the
    mode (only with `control_step(..., margin=True)`, else None).
    """

    u: np.ndarray
    w_dot: np.ndarray | None
    s: np.ndarray
    V: np.ndarray
    d_min: np.ndarray
    kappa: np.ndarray
    margin: np.ndarray | None = None


def control_step(build: Build, controller: str, t, t_k, w, phi, rows, w_d, wd_dot, obstacles, *,
                 margin: bool = False, head: bool = True) -> StepResult:
    """Eq (21) (smooth) or (17) (previous) at time t in the mode whose row mask is `rows`.

    w (...,3), phi (...,n), rows (...,m) bool, w_d / wd_dot (...,3), obstacles (...,k,2).
    One pose batch may be evaluated in several modes by broadcasting (w (3,), rows (N, m)).
    margin=True also returns the stability margin (model.stability_margin) of the pose with the
    mode's grounded axes (the guard of the tick and of the prediction), from the same kinematics.
    head=False skips w_dot (None): the prediction knows w in closed form (selection.predict_costs).
    """
    w = np.asarray(w, dtype=float)
    rows = np.asarray(rows, dtype=bool)
    f = frame(build, w, phi)
    A, B = constraint_matrices_f(build, f)
    v = main_task_v(build.K, w, w_d, wd_dot)
    V, d_min, eta = obstacle_terms_f(build, f, obstacles)
    k = kappa(build, t, t_k, controller)
    G = gram(A, rows)[1]
    u, w_dot = control_law_w(build, A, B, rows, v, eta, k, controller, G if head else None)
    return StepResult(
        u=u,
        w_dot=w_dot,
        s=singularity_from_gram(G),
        V=V,
        d_min=d_min,
        kappa=np.full(V.shape, k),
        margin=stability_margin_f(build, w, f, rows[..., : build.n]) if margin else None,
    )
