"""Forward kinematics and the velocity constraints A(theta) w_dot = B(theta) u  (paper §2, DESIGN.md §1).

Conventions: indices 0-based; e(a) = (cos a, sin a), e_perp(a) = (-sin a, cos a).
w = [x_h, y_h, theta_h]; theta_i = theta_h + sum_{j<=i} phi_j;  u = [phi_dot (n), rho_dot (n_w)].
Every function is batched over leading axes "...".

Performance (docs/performance.md): the same functions serve the 1-pose control tick and the
N-candidate selector, so they are written for a small, fixed number of numpy calls per pose batch.
`frame()` computes once per pose what A, B, the obstacle cost and the stability check share
(cos/sin of every attitude, their prefix sums, the axis points). The sums of eqs (5)-(10),
sum_{s=j}^{i-1} cos/sin(theta_i - theta_s), are written with the angle-difference identities as
u_i . (P_i - P_j), where P_i = sum_{s<i} e(theta_s): O(n^2) products instead of n^2 cos/sin and
a suffix cumsum (agrees with the direct formula to ~1e-15; tests/test_perf_core.py).
"""
from __future__ import annotations

import weakref
from typing import NamedTuple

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


class _Consts(NamedTuple):
    """Per-build constants of the row structure of (11)-(12), computed once per Build."""

    ridx: np.ndarray  # (m,) axis index of row r: r for axis rows, j_k for wheel rows
    w_same: np.ndarray  # (m, 2) u_r = w_same * e(theta_ridx) + w_swap * e(theta_ridx)[::-1]
    w_swap: np.ndarray
    a01: np.ndarray  # (m, 2) A[r, :2] = u_r[::-1] * a01
    a2_off: np.ndarray  # (m,) A[r, 2] = a2_off + a2_gain * (u_r.e_h + 2 u_r.P_r)
    a2_gain: np.ndarray
    lower: np.ndarray  # (m, n) float, 1 where column j <= ridx(r)
    b_off: np.ndarray  # (m, 1) B[r, j] = lower * (b_off + b_gain * (Q_r - u_r.P_j))
    b_gain: np.ndarray  # (m, 1)
    b_right: np.ndarray  # (m, n_w): the constant rho columns, -r_w on the wheel diagonal
    diag_cols: np.ndarray  # (m,) = ridx, column of the diagonal element in the phi block (axis rows)
    arange_m: np.ndarray


_CONSTS: "weakref.WeakKeyDictionary[Build, _Consts]" = weakref.WeakKeyDictionary()


def consts(build: Build) -> _Consts:
    c = _CONSTS.get(build)
    if c is None:
        c = _CONSTS[build] = _make_consts(build)
    return c


def _make_consts(build: Build) -> _Consts:
    n, n_w, l = build.n, build.n_w, build.l
    m = n + n_w
    ridx = np.concatenate((np.arange(n), build.wheel_axis)).astype(np.intp)
    wheel = np.arange(m) >= n
    w_same = np.where(wheel[:, None], 0.0, 1.0) * np.ones((m, 2))
    w_swap = np.where(wheel[:, None], np.array([1.0, -1.0]), 0.0)
    beta = np.where(wheel, 1.0, -1.0)  # -1 axis rows (cos sums), +1 wheel rows (sin sums)
    a01 = -beta[:, None] * np.array([1.0, -1.0])
    a2_off = np.concatenate((np.full(n, -l), -build.l_w))
    a2_gain = l * beta
    lower = (np.arange(n)[None, :] <= ridx[:, None]).astype(float)
    b_off = np.concatenate((np.full(n, l), build.l_w))[:, None]
    b_gain = (-2.0 * l * beta)[:, None]  # +2l axis rows, -2l wheel rows
    b_right = np.zeros((m, n_w))
    b_right[n + np.arange(n_w), np.arange(n_w)] = -build.r_w
    return _Consts(ridx, w_same, w_swap, a01, a2_off, a2_gain, lower, b_off, b_gain, b_right,
                   ridx.copy(), np.arange(m))


class Frame(NamedTuple):
    """What one pose batch shares: E (..., n+1, 2) = e(theta_h), e(theta_1..n); P (..., n, 2) =
    sum_{s<i} e(theta_s) (exclusive prefix over the links); axes (..., n, 2) the wheel-axis points."""

    E: np.ndarray
    P: np.ndarray
    axes: np.ndarray


def frame(build: Build, w: np.ndarray, phi: np.ndarray) -> Frame:
    """The shared trigonometry of a pose batch (see `Frame`). w (...,3), phi (...,n)."""
    w = np.asarray(w, dtype=float)
    phi = np.asarray(phi, dtype=float)
    batch = w.shape[:-1] if w.shape[:-1] == phi.shape[:-1] else np.broadcast_shapes(w.shape[:-1], phi.shape[:-1])
    n, l = build.n, build.l
    th = np.empty(batch + (n + 1,))
    th[..., 0] = w[..., 2]
    th[..., 1:] = np.cumsum(phi, axis=-1)
    th[..., 1:] += th[..., :1]
    E = np.empty(batch + (n + 1, 2))
    np.cos(th, out=E[..., 0])
    np.sin(th, out=E[..., 1])
    El = E[..., 1:, :]
    C = np.cumsum(El, axis=-2)
    P = C - El
    # axis_i = p_h + l e_h + 2l sum_{s<i} e_s + l e_i = base + l (2 C_i - e_i)
    base = w[..., None, :2] + l * E[..., :1, :]
    axes = base + l * (C + P)
    return Frame(E, P, axes)


def axis_points(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Wheel-axis points (x_i, y_i): (...,3), (...,n) -> (..., n, 2).

    joint_1 = p_h + l e(theta_h); axis_i = joint_i + l e(theta_i); joint_{i+1} = axis_i + l e(theta_i).
    """
    return frame(build, w, phi).axes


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


def contact_points_f(build: Build, f: Frame) -> np.ndarray:
    """Both wheel contacts of every axis from a Frame: (..., 2n, 2), axis i at rows 2i (+) and 2i+1 (-)."""
    El = f.E[..., 1:, :]
    off = (0.5 * build.tread) * El[..., ::-1] * np.array([-1.0, 1.0])  # tread/2 e_perp(theta_i)
    out = np.empty(f.axes.shape[:-2] + (build.n, 2, 2))
    np.add(f.axes, off, out=out[..., 0, :])
    np.subtract(f.axes, off, out=out[..., 1, :])
    return out.reshape(f.axes.shape[:-2] + (2 * build.n, 2))


def contact_points(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Both wheel contacts of every axis, at axis_i +- tread/2 e_perp(theta_i): (..., n, 2, 2)."""
    f = frame(build, w, phi)
    return contact_points_f(build, f).reshape(f.axes.shape[:-2] + (build.n, 2, 2))


def _suffix_sums(M: np.ndarray) -> np.ndarray:
    """R[..., i, j] = sum_{s=j}^{i-1} M[..., i, s]  (strictly-lower part, summed from column j on).
    The straightforward form of the sums in eqs (7), (10), (12); kept as the reference for tests."""
    n = M.shape[-1]
    low = np.tril(M, k=-1)
    return np.flip(np.cumsum(np.flip(low, axis=-1), axis=-1), axis=-1) * (np.arange(n)[None, :] <= np.arange(n)[:, None])


def constraint_matrices_f(build: Build, f: Frame) -> tuple[np.ndarray, np.ndarray]:
    """A, B of eq (11) from a Frame (see `constraint_matrices`)."""
    k = consts(build)
    El = f.E[..., 1:, :]
    Eg = El[..., k.ridx, :]  # (..., m, 2) e(theta_{ridx r})
    U = Eg * k.w_same + Eg[..., ::-1] * k.w_swap  # axis rows e(theta_i); wheel rows (sin, -cos)(theta_j)
    UP = U @ f.P.swapaxes(-1, -2)  # (..., m, n): u_r . P_j
    Q = UP[..., k.arange_m, k.ridx]  # u_r . P_{ridx r}: cos/sin sums from s = 0 (exactly the diagonal)
    batch = UP.shape[:-2]
    m = k.ridx.shape[0]
    n = build.n
    A = np.empty(batch + (m, 3))
    np.multiply(U[..., ::-1], k.a01, out=A[..., :2])
    H = U @ f.E[..., 0, :, None]  # (..., m, 1) u_r . e_h
    A[..., 2] = k.a2_off + k.a2_gain * (H[..., 0] + 2.0 * Q)
    B = np.empty(batch + (m, m))
    Bl = B[..., :n]
    np.subtract(Q[..., None], UP, out=Bl)  # sum_{s=j}^{ridx-1}: exactly 0 at j = ridx (diagonal l stays exact)
    Bl *= k.b_gain
    Bl += k.b_off
    Bl *= k.lower
    B[..., n:] = k.b_right
    return A, B


def constraint_matrices(build: Build, w: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A(theta), B(theta) of eq (11) for all wheels grounded.

    w (..., 3), phi (..., n)  ->  A (..., n+n_w, 3), B (..., n+n_w, n+n_w).
    Rows 0..n-1: no side slip of axis i (eqs 1, 5-7); rows n+k: rolling of active wheel k (eq 2, 8-10).
    Eq (10) is corrected per DESIGN.md §1 (no `1 +` inside the brace).
    """
    return constraint_matrices_f(build, frame(build, w, phi))


def b_diagonal(build: Build) -> np.ndarray:
    """The constant diagonal of B: l for the axis rows, -r_w for the wheel rows. (n+n_w,)"""
    return np.concatenate((np.full(build.n, build.l), np.full(build.n_w, -build.r_w)))


def solve_B(build: Build, B: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x = B^{-1} y exploiting eq (12): B = [[B_a, 0], [B_b_phi, -r_w I]], B_a lower triangular, diagonal l.

    B (..., m, m), y (..., m) -> (..., m). Forward substitution over the n axis rows, closed form for the wheels.
    """
    n = build.n
    x = np.empty(np.broadcast_shapes(B.shape[:-1], y.shape))
    xa = x[..., :n]
    inv_l = 1.0 / build.l
    x[..., 0] = y[..., 0] * inv_l
    for i in range(1, n):  # eq (12): lower triangular with constant diagonal l
        x[..., i] = (y[..., i] - (B[..., i, :i] * xa[..., :i]).sum(-1)) * inv_l
    if build.n_w:
        x[..., n:] = (y[..., n:] - (B[..., n:, :n] @ xa[..., :, None])[..., 0]) * (-1.0 / build.r_w)
    return x
