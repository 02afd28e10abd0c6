"""Sub-task cost V(q) = sum_i 1/d_i (eq 29) over the wheel axes and every obstacle, and eta = dV/d[phi, rho] (eq 20)."""
from __future__ import annotations

import numpy as np

from ..config import Build
from ..model.kinematics import axis_points, e_perp, thetas

D_FLOOR = 1e-3  # [m] distances are floored here so that V and eta stay finite at contact


def obstacle_terms(build: Build, w: np.ndarray, phi: np.ndarray, obstacles: np.ndarray):
    """V, d_min and eta in one pass.

    w (...,3), phi (...,n), obstacles (..., k, 2) (k may be 0)
      -> V (...,), d_min (...,) [m, inf when k = 0], eta (..., n+n_w).
    eta_j = dV/dphi_j = sum_{s>=j} dV/dtheta_s, with dp_i/dtheta_s = 2l e_perp(theta_s) for s<i and
    l e_perp(theta_i) for s=i (DESIGN.md §3); dV/drho = 0.
    """
    p = axis_points(build, w, phi)  # (..., n, 2)
    obstacles = np.asarray(obstacles, dtype=float)
    diff = p[..., None, :, :] - obstacles[..., :, None, :]  # (..., k, n, 2)
    d = np.maximum(np.hypot(diff[..., 0], diff[..., 1]), D_FLOOR)  # (..., k, n)
    V = (1.0 / d).sum(axis=(-1, -2))
    d_min = d.min(axis=(-1, -2)) if obstacles.shape[-2] else np.full(V.shape, np.inf)
    g = -(diff / d[..., None] ** 3).sum(axis=-3)  # dV/dp_i, (..., n, 2)
    th = thetas(w, phi)
    ep = e_perp(th)  # (..., n, 2)
    G_after = np.flip(np.cumsum(np.flip(g, axis=-2), axis=-2), axis=-2) - g  # sum_{i>s} g_i
    dV_dth = build.l * (2.0 * (ep * G_after).sum(-1) + (ep * g).sum(-1))  # (..., n)
    dV_dphi = np.flip(np.cumsum(np.flip(dV_dth, axis=-1), axis=-1), axis=-1)
    eta = np.concatenate((dV_dphi, np.zeros(dV_dphi.shape[:-1] + (build.n_w,))), axis=-1)
    return V, d_min, eta


def cost_V(build: Build, w, phi, obstacles) -> np.ndarray:
    """V(q) = sum 1/d_i, eq (29). (...,)"""
    return obstacle_terms(build, w, phi, obstacles)[0]
