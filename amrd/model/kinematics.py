"""Forward kinematics and the velocity constraints A(theta) w_dot = B(theta) u  (paper §2, DESIGN.md §1).

Conventions: indices 0-based; e(a) = (cos a, sin a), e_perp(a) = (-sin a, cos a).
w = [x_h, y_h, theta_h]; theta_i = theta_h + sum_{j<=i} phi_j;  u = [phi_dot (n), rho_dot (n_w)].
Every function is batched over leading axes "...".
"""
from __future__ import annotations

import numpy as np

from ..config import Build


def e(a: np.ndarray) -> np.ndarray:
    """(..., ) -> (..., 2) unit vector (cos a, sin a)."""
    return np.stack((np.cos(a), np.sin(a)), axis=-1)


def e_perp(a: np.ndarray) -> np.ndarray:
    """(..., ) -> (..., 2) unit vector (-sin a, cos a)."""
    return np.stack((-np.sin(a), np.cos(a)), axis=-1)


def thetas(w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Link attitudes theta_i = theta_h + sum_{j<=i} phi_j.  w (...,3), phi (...,n) -> (...,n)."""
    return w[..., 2:3] + np.cumsum(phi, axis=-1)


def axis_points(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Wheel-axis points (x_i, y_i): (...,3), (...,n) -> (..., n, 2).

    joint_1 = p_h + l e(theta_h); axis_i = joint_i + l e(theta_i); joint_{i+1} = axis_i + l e(theta_i).
    """
    l = build.l
    th = thetas(w, phi)
    steps = 2.0 * l * e(th)  # (...,n,2): joint_i -> joint_{i+1}
    joints = w[..., None, :2] + l * e(w[..., 2])[..., None, :] + np.cumsum(steps, axis=-2) - steps
    return joints + l * e(th)


def joint_points(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Yaw-joint points joint_1..joint_n and the tail end: (..., n+1, 2)."""
    l = build.l
    th = thetas(w, phi)
    steps = 2.0 * l * e(th)
    j0 = w[..., None, :2] + l * e(w[..., 2])[..., None, :]
    return np.concatenate((j0, j0 + np.cumsum(steps, axis=-2)), axis=-2)


def wheel_points(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Active-wheel contact points p_wk = axis_{j_k} + l_wk e_perp(theta_{j_k}): (..., n_w, 2)."""
    th = thetas(w, phi)
    ax = axis_points(build, w, phi)
    j = build.wheel_axis
    return ax[..., j, :] + build.l_w[:, None] * e_perp(th[..., j])


def contact_points(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Both wheel contacts of every axis, at axis_i +- tread/2 e_perp(theta_i): (..., n, 2, 2)."""
    th = thetas(w, phi)
    ax = axis_points(build, w, phi)
    off = 0.5 * build.tread * e_perp(th)
    return np.stack((ax + off, ax - off), axis=-2)


def _suffix_sums(M: np.ndarray) -> np.ndarray:
    """R[..., i, j] = sum_{s=j}^{i-1} M[..., i, s]  (strictly-lower part, summed from column j on)."""
    n = M.shape[-1]
    low = np.tril(M, k=-1)
    return np.flip(np.cumsum(np.flip(low, axis=-1), axis=-1), axis=-1) * (np.arange(n)[None, :] <= np.arange(n)[:, None])


def constraint_matrices(build: Build, w: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A(theta), B(theta) of eq (11) for all wheels grounded.

    w (..., 3), phi (..., n)  ->  A (..., n+n_w, 3), B (..., n+n_w, n+n_w).
    Rows 0..n-1: no side slip of axis i (eqs 1, 5-7); rows n+k: rolling of active wheel k (eq 2, 8-10).
    Eq (10) is corrected per DESIGN.md §1 (no `1 +` inside the brace).
    """
    w = np.asarray(w, dtype=float)
    phi = np.asarray(phi, dtype=float)
    n, n_w, l = build.n, build.n_w, build.l
    batch = np.broadcast_shapes(w.shape[:-1], phi.shape[:-1])
    w = np.broadcast_to(w, batch + (3,))
    phi = np.broadcast_to(phi, batch + (n,))
    th = thetas(w, phi)
    th_h = w[..., 2]
    D = th[..., :, None] - th[..., None, :]  # D[i, s] = theta_i - theta_s
    Rc = _suffix_sums(np.cos(D))  # sum_{s=j}^{i-1} cos(theta_i - theta_s)
    Rs = _suffix_sums(np.sin(D))
    lower = np.tril(np.ones((n, n), dtype=bool))

    A = np.empty(batch + (n + n_w, 3))
    B = np.zeros(batch + (n + n_w, n + n_w))
    # axis rows, eqs (5)-(7)
    A[..., :n, 0] = np.sin(th)
    A[..., :n, 1] = -np.cos(th)
    A[..., :n, 2] = -l * (1.0 + np.cos(th - th_h[..., None]) + 2.0 * Rc[..., :, 0])
    B[..., :n, :n] = np.where(lower, l + 2.0 * l * Rc, 0.0)
    if n_w:
        j = build.wheel_axis
        lw = build.l_w
        thj = th[..., j]
        # wheel rows, eqs (8)-(10) corrected
        A[..., n:, 0] = np.cos(thj)
        A[..., n:, 1] = np.sin(thj)
        A[..., n:, 2] = -lw + l * (np.sin(thj - th_h[..., None]) + 2.0 * Rs[..., j, 0])
        B[..., n:, :n] = np.where(lower[j], lw[:, None] - 2.0 * l * Rs[..., j, :], 0.0)
        idx = np.arange(n_w)
        B[..., n + idx, n + idx] = -build.r_w
    return A, B


def b_diagonal(build: Build) -> np.ndarray:
    """The constant diagonal of B: l for the axis rows, -r_w for the wheel rows. (n+n_w,)"""
    return np.concatenate((np.full(build.n, build.l), np.full(build.n_w, -build.r_w)))


def solve_B(build: Build, B: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x = B^{-1} y exploiting eq (12): B = [[B_a, 0], [B_b_phi, -r_w I]], B_a lower triangular, diagonal l.

    B (..., m, m), y (..., m) -> (..., m). Forward substitution over the n axis rows, closed form for the wheels.
    """
    n = build.n
    x = np.empty(np.broadcast_shapes(B.shape[:-1], y.shape))
    Ba = B[..., :n, :n]
    inv_l = 1.0 / build.l
    for i in range(n):  # eq (12): lower triangular with constant diagonal l
        acc = y[..., i] - np.einsum("...j,...j->...", Ba[..., i, :i], x[..., :i]) if i else y[..., i]
        x[..., i] = acc * inv_l
    if build.n_w:
        x[..., n:] = (y[..., n:] - np.einsum("...kj,...j->...k", B[..., n:, :n], x[..., :n])) / (-build.r_w)
    return x
