"""Joint inputs: the previous method (17)-(20) and the smooth method (21)-(22), batched over leading axes.

Shapes: m = n + n_w rows; A (..., m, 3), B (..., m, m), rows (..., m) bool (T_sigma as a mask),
v (..., 3), eta (..., m) -> u (..., m) = [phi_dot, rho_dot].
"""
from __future__ import annotations

import math

import numpy as np

from amrd.build.config import Build
from amrd.model.kinematics import solve_B
from amrd.model.modes import gram


def wrap(a):
    """Angle to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def main_task_v(K: np.ndarray, w, w_d, wd_dot) -> np.ndarray:
    """v = w_d_dot - K (w - w_d), the angle error wrapped (eqs 18, 22). (..., 3)"""
    err = np.asarray(w, dtype=float) - w_d
    err[..., 2] = wrap(err[..., 2])
    return wd_dot - K * err


def kappa(build: Build, t, t_k, controller: str | None = None):
    """Sub-task gain. cosine: c (cos(2 pi (t - t_k)/dT) - 1), zero at every switching time (Fig. 5b);
    constant: -c (the previous method's kappa = -1)."""
    controller = controller or build.controller
    shape = build.kappa_shape
    if shape == "auto":
        shape = "cosine" if controller == "smooth" else "constant"
    scalar = isinstance(t, (float, int)) and isinstance(t_k, (float, int))
    if shape == "constant":
        return np.float64(-build.kappa_c) if scalar else -build.kappa_c + 0.0 * np.asarray(t, dtype=float)
    if scalar:
        return np.float64(build.kappa_c * (math.cos(2.0 * math.pi * (t - t_k) / build.dT) - 1.0))
    return build.kappa_c * (np.cos(2.0 * np.pi * (np.asarray(t, dtype=float) - t_k) / build.dT) - 1.0)


def _masked(B, rows):
    """B_m = T_sigma B with the lifted rows zeroed, and G = B_m B_m^T + diag(lifted) (invertible)."""
    Bm = B * rows[..., :, None]
    G = Bm @ Bm.swapaxes(-1, -2)
    m = B.shape[-1]
    G.reshape(G.shape[:-2] + (m * m,))[..., :: m + 1] += ~rows
    return Bm, G


_I3 = np.eye(3)


def _matvec(M, x):
    return (M @ x[..., None])[..., 0]


def null_projection(B, rows, eta) -> np.ndarray:
    """(I - B_sigma^+ B_sigma) eta = eta - B_sigma^T (B_sigma B_sigma^T)^{-1} B_sigma eta  (eq 19). (..., m)

    Masked rows give zero right-hand sides, so the padded diagonal does not change the result.
    """
    Bm, G = _masked(B, rows)
    y = np.linalg.solve(G, Bm @ eta[..., None])
    return eta - (Bm.swapaxes(-1, -2) @ y)[..., 0]


def previous_main(B, A, rows, v) -> np.ndarray:
    """u_hat_sigma = B_sigma^+ A_sigma v  (eq 18). (..., m)"""
    Bm, G = _masked(B, rows)
    Av = _matvec(A, v) * rows
    y = np.linalg.solve(G, Av[..., None])
    return (Bm.swapaxes(-1, -2) @ y)[..., 0]


def smooth_main(build: Build, A, B, v) -> np.ndarray:
    """u_tilde = B^{-1} A v  (eq 22), by forward substitution on the triangular B. (..., m)"""
    return solve_B(build, B, _matvec(A, v))


def control_law(build: Build, A, B, rows, v, eta, kappa_t, controller: str) -> np.ndarray:
    """u = u_main + kappa (I - B_sigma^+ B_sigma) eta: eq (21) for 'smooth', eq (17) for 'previous'.

    One LAPACK call per update. Smooth: B^{-1} A v (eq 22) and the projection's
    (B_sigma B_sigma^T)^{-1} B_sigma eta are two m x m systems solved by one batched np.linalg.solve
    (stacked on a new axis); when kappa is zero everywhere (every switching time of the smooth method)
    the projection is not computed and B^{-1} A v is forward substitution (`smooth_main`). Previous:
    the pseudo-inverse and the projection share one factorisation of B_sigma B_sigma^T (two
    right-hand sides). Same results as `smooth_main` + `null_projection` / `previous_main` to ~1e-15
    (tests/unit/amrd/test_perf_core.py).
    """
    return control_law_w(build, A, B, rows, v, eta, kappa_t, controller)[0]


def control_law_w(build: Build, A, B, rows, v, eta, kappa_t, controller: str, G3=None):
    """`control_law`, and with G3 = A_sigma^T A_sigma (modes.gram) also w_dot (else None).

    The grounded constraints give A_sigma w_dot = B_sigma u = A_sigma v for both laws (B_sigma has full
    row rank, so B_sigma B_sigma^+ B_sigma = B_sigma kills the sub-task term): `head_velocity_g`'s
    Tikhonov system becomes (G3 + eps I) w_dot = G3 v, independent of u. For one update of the smooth
    law with kappa != 0 it is the third system of the same stacked solve (padded to m x m with the
    identity); batches solve it as (N, 3, 3) systems.
    """
    k = np.asarray(kappa_t, dtype=float)
    if controller == "smooth":
        if not (k != 0.0 if k.ndim == 0 else k.any()):
            u = smooth_main(build, A, B, v) + 0.0 * rows  # kappa(t_k) = 0: u = u_tilde in every mode (broadcast to the mode batch)
            return u, (None if G3 is None else _tikhonov_w(G3, v))
        Bm = B * rows[..., :, None]
        m = B.shape[-1]
        shape = Bm.shape[:-2]
        if A.shape[:-2] != shape or v.shape[:-1] != shape or eta.shape[:-1] != shape:
            shape = np.broadcast_shapes(shape, A.shape[:-2], v.shape[:-1], eta.shape[:-1])
        # one update (the tick): the head system rides in the same LAPACK call (padded to m x m); a batch
        # solves it as its own 3 x 3 systems (padding N systems to m x m costs more than the call)
        stack_head = G3 is not None and shape == () and G3.shape == (3, 3)
        ns = 3 if stack_head else 2
        M = np.empty(shape + (ns, m, m))
        M[..., 0, :, :] = B
        np.matmul(Bm, Bm.swapaxes(-1, -2), out=M[..., 1, :, :])
        M.reshape(shape + (ns, m * m))[..., 1, :: m + 1] += ~rows  # G = B_m B_m^T + diag(lifted), invertible
        R = np.zeros(shape + (ns, m, 1))
        vc = v[..., :, None]
        np.matmul(A, vc, out=R[..., 0, :, :])
        np.matmul(Bm, eta[..., :, None], out=R[..., 1, :, :])
        if stack_head:
            Id, C = _tikhonov_consts(m)
            M[..., 2, :, :] = Id  # identity, 1e-24 on the first three diagonal entries
            M[..., 2, :3, :3] += (G3.reshape(G3.shape[:-2] + (9,)) @ C).reshape(G3.shape)  # + G3 + 1e-12 trace(G3) I
            np.matmul(G3, vc, out=R[..., 2, :3, :])
        y = np.linalg.solve(M, R)
        z = (Bm.swapaxes(-1, -2) @ y[..., 1, :, :])[..., 0]  # B_sigma^+ B_sigma eta
        u = y[..., 0, :, 0] + k[..., None] * (eta - z)
        if G3 is None:
            return u, None
        return u, (y[..., 2, :3, 0] if stack_head else _tikhonov_w(G3, v))
    if controller == "previous":
        Bm, G = _masked(B, rows)
        Av = _matvec(A, v) * rows
        rhs = np.stack(np.broadcast_arrays(Av, _matvec(Bm, eta)), axis=-1)  # (..., m, 2)
        y = np.linalg.solve(G, rhs)
        z = Bm.swapaxes(-1, -2) @ y  # [B_sigma^+ A_sigma v, B_sigma^+ B_sigma eta]
        u = z[..., 0] + k[..., None] * (eta - z[..., 1])
        return u, (None if G3 is None else _tikhonov_w(G3, v))
    raise ValueError(f"unknown controller {controller!r}, expected 'smooth' or 'previous'")


_TIK: dict = {}


def _tikhonov_consts(m: int):
    """The padded head-velocity system of `control_law_w`: (m, m) identity with 1e-24 on the first three
    diagonal entries, and the (9, 9) map G3 -> G3 + 1e-12 trace(G3) I on flattened 3 x 3 matrices, so that
    Id + pad(G3 @ C) = pad(G3 + eps I) + the identity on the padding, eps = `_tikhonov_eps`."""
    r = _TIK.get(m)
    if r is None:
        Id = np.eye(m)
        Id[[0, 1, 2], [0, 1, 2]] = 1e-24
        C = np.eye(9)
        C[np.ix_([0, 4, 8], [0, 4, 8])] += 1e-12
        r = _TIK[m] = (Id, C)
    return r


def _tikhonov_eps(G):
    """The Tikhonov floor of `head_velocity_g`: 1e-12 (trace G + 1e-12). (...,)"""
    return 1e-12 * (np.add.reduce(G.reshape(G.shape[:-2] + (9,))[..., ::4], axis=-1) + 1e-12)


def _tikhonov_w(G3, v):
    """(G3 + eps I) w_dot = G3 v: `head_velocity_g` for a u of either law (see `control_law_w`). (..., 3)"""
    return np.linalg.solve(G3 + _tikhonov_eps(G3)[..., None, None] * _I3, G3 @ v[..., :, None])[..., 0]


def head_velocity_g(Am, G, B, u) -> np.ndarray:
    """`head_velocity` from A_sigma (lifted rows zeroed) and its Gram matrix (modes.gram). (..., 3)"""
    rhs = Am.swapaxes(-1, -2) @ (B @ u[..., None])  # A_sigma^T B_sigma u (Am's lifted rows are 0)
    # Tikhonov floor: at a singular pose (e.g. a straight passive-wheel snake) the unconstrained
    # direction gets the minimum-norm answer instead of an exception.
    eps = 1e-12 * (np.trace(G, axis1=-2, axis2=-1) + 1e-12)
    return np.linalg.solve(G + eps[..., None, None] * _I3, rhs)[..., 0]


def head_velocity(A, B, rows, u) -> np.ndarray:
    """w_dot that the grounded constraints impose, A_sigma w_dot = B_sigma u solved in least squares (eq 16). (..., 3)"""

    Am, G = gram(A, rows)
    return head_velocity_g(Am, G, B, u)
