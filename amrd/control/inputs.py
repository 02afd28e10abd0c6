"""Joint inputs: the previous method (17)-(20) and the smooth method (21)-(22), batched over leading axes.

Shapes: m = n + n_w rows; A (..., m, 3), B (..., m, m), rows (..., m) bool (T_sigma as a mask),
v (..., 3), eta (..., m) -> u (..., m) = [phi_dot, rho_dot].
"""
from __future__ import annotations

import numpy as np

from ..config import Build
from ..model.kinematics import solve_B


def wrap(a):
    """Angle to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def main_task_v(K: np.ndarray, w, w_d, wd_dot) -> np.ndarray:
    """v = w_d_dot - K (w - w_d), the angle error wrapped (eqs 18, 22). (..., 3)"""
    err = np.asarray(w, dtype=float) - w_d
    err = np.concatenate((err[..., :2], wrap(err[..., 2:3])), axis=-1)
    return wd_dot - K * err


def kappa(build: Build, t, t_k, controller: str | None = None):
    """Sub-task gain. cosine: c (cos(2 pi (t - t_k)/dT) - 1), zero at every switching time (Fig. 5b);
    constant: -c (the previous method's kappa = -1)."""
    controller = controller or build.controller
    shape = build.kappa_shape
    if shape == "auto":
        shape = "cosine" if controller == "smooth" else "constant"
    if shape == "constant":
        return -build.kappa_c + 0.0 * np.asarray(t, dtype=float)
    return build.kappa_c * (np.cos(2.0 * np.pi * (np.asarray(t, dtype=float) - t_k) / build.dT) - 1.0)


def _masked(B, rows):
    """B_m = T_sigma B with the lifted rows zeroed, and G = B_m B_m^T + diag(lifted) (invertible)."""
    Bm = B * rows[..., :, None]
    G = np.einsum("...ij,...kj->...ik", Bm, Bm)
    idx = np.arange(B.shape[-1])
    G[..., idx, idx] += ~rows
    return Bm, G


def null_projection(B, rows, eta) -> np.ndarray:
    """(I - B_sigma^+ B_sigma) eta = eta - B_sigma^T (B_sigma B_sigma^T)^{-1} B_sigma eta  (eq 19). (..., m)

    Masked rows give zero right-hand sides, so the padded diagonal does not change the result.
    """
    Bm, G = _masked(B, rows)
    y = np.linalg.solve(G, np.einsum("...ij,...j->...i", Bm, eta)[..., None])[..., 0]
    return eta - np.einsum("...ji,...j->...i", Bm, y)


def previous_main(B, A, rows, v) -> np.ndarray:
    """u_hat_sigma = B_sigma^+ A_sigma v  (eq 18). (..., m)"""
    Bm, G = _masked(B, rows)
    Av = np.einsum("...ij,...j->...i", A, v) * rows
    y = np.linalg.solve(G, Av[..., None])[..., 0]
    return np.einsum("...ji,...j->...i", Bm, y)


def smooth_main(build: Build, A, B, v) -> np.ndarray:
    """u_tilde = B^{-1} A v  (eq 22), by forward substitution on the triangular B. (..., m)"""
    return solve_B(build, B, np.einsum("...ij,...j->...i", A, v))


def control_law(build: Build, A, B, rows, v, eta, kappa_t, controller: str) -> np.ndarray:
    """u = u_main + kappa (I - B_sigma^+ B_sigma) eta: eq (21) for 'smooth', eq (17) for 'previous'."""
    if controller == "smooth":
        u_main = smooth_main(build, A, B, v)
    elif controller == "previous":
        u_main = previous_main(B, A, rows, v)
    else:
        raise ValueError(f"unknown controller {controller!r}, expected 'smooth' or 'previous'")
    k = np.asarray(kappa_t, dtype=float)[..., None]
    return u_main + k * null_projection(B, rows, eta)


def head_velocity(A, B, rows, u) -> np.ndarray:
    """w_dot that the grounded constraints impose, A_sigma w_dot = B_sigma u solved in least squares (eq 16). (..., 3)"""
    Am = A * rows[..., :, None]
    G = np.einsum("...ri,...rj->...ij", Am, Am)
    rhs = np.einsum("...ri,...r->...i", Am, np.einsum("...ij,...j->...i", B, u) * rows)
    # Tikhonov floor: at a singular pose (e.g. a straight passive-wheel snake) the unconstrained
    # direction gets the minimum-norm answer instead of an exception.
    eps = 1e-12 * (np.trace(G, axis1=-2, axis2=-1) + 1e-12)
    return np.linalg.solve(G + eps[..., None, None] * np.eye(3), rhs[..., None])[..., 0]
