"""Sub-task cost V(q) = sum_i 1/d_i (eq 29) over the wheel axes and every obstacle, and eta = dV/d[phi, rho] (eq 20)."""
from __future__ import annotations

import numpy as np

from ..config import Build
from ..model.kinematics import Frame, frame

D_FLOOR = 1e-3  # [m] distances are floored here so that V and eta stay finite at contact
_PERP = np.array([-1.0, 1.0])


def obstacle_terms_f(build: Build, f: Frame, obstacles: np.ndarray):
    """V, d_min, eta from a Frame (see `obstacle_terms`)."""
    p = f.axes  # (..., n, 2)
    obstacles = np.asarray(obstacles, dtype=float)
    diff = p[..., None, :, :] - obstacles[..., :, None, :]  # (..., k, n, 2)
    d = np.maximum(np.hypot(diff[..., 0], diff[..., 1]), D_FLOOR)  # (..., k, n)
    inv = 1.0 / d
    V = inv.sum(axis=(-1, -2))
    d_min = d.min(axis=(-1, -2)) if obstacles.shape[-2] else np.full(V.shape, np.inf)
    g = -(diff * (inv * inv * inv)[..., None]).sum(axis=-3)  # dV/dp_i, (..., n, 2)
    ep = f.E[..., 1:, ::-1] * _PERP  # e_perp(theta_i), (..., n, 2)
    # dV/dtheta_s = l e_perp_s . (2 sum_{i>s} g_i + g_s) = l e_perp_s . (2 sum_{i>=s} g_i - g_s)
    G_from = np.cumsum(g[..., ::-1, :], axis=-2)[..., ::-1, :]
    dV_dth = (ep * (2.0 * G_from - g)).sum(-1)
    n = build.n
    eta = np.zeros(dV_dth.shape[:-1] + (build.m,))
    np.cumsum(dV_dth[..., ::-1], axis=-1, out=eta[..., n - 1::-1] if n else eta[..., :0])  # sum_{s>=j}
    eta[..., :n] *= build.l
    return V, d_min, eta


def obstacle_terms(build: Build, w: np.ndarray, phi: np.ndarray, obstacles: np.ndarray):
    """V, d_min and eta in one pass.

    w (...,3), phi (...,n), obstacles (..., k, 2) (k may be 0)
      -> V (...,), d_min (...,) [m, inf when k = 0], eta (..., n+n_w).
    eta_j = dV/dphi_j = sum_{s>=j} dV/dtheta_s, with dp_i/dtheta_s = 2l e_perp(theta_s) for s<i and
    l e_perp(theta_i) for s=i (DESIGN.md §3); dV/drho = 0.
    """
    return obstacle_terms_f(build, frame(build, w, phi), obstacles)


def cost_V(build: Build, w, phi, obstacles) -> np.ndarray:
    """V(q) = sum 1/d_i, eq (29). (...,)"""
    return obstacle_terms(build, w, phi, obstacles)[0]
