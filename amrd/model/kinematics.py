"""Forward kinematics and the velocity constraints A(theta) w_dot = B(theta) u  (paper §2, docs/design.md §Model).

Conventions: indices 0-based; e(a) = (cos a, sin a), e_perp(a) = (-sin a, cos a).
w = [x_h, y_h, theta_h]; theta_i = theta_h + sum_{j<=i} phi_j;  u = [phi_dot (n), rho_dot (n_w)].
Every function is batched over leading axes "...".

Performance (docs/performance.md): the same functions serve the 1-pose control tick and the
N-candidate selector, so they are written for a small, fixed number of numpy calls per pose batch.
`frame()` computes once per pose what A, B, the obstacle cost and the stability check share
(cos/sin of every attitude, their prefix sums, the axis points). The sums of eqs (5)-(10),
sum_{s=j}^{i-1} cos/sin(theta_i - theta_s), are written with the angle-difference identities as
u_i . (P_i - P_j), where P_i = sum_{s<i} e(theta_s): O(n^2) products instead of n^2 cos/sin and
a suffix cumsum (agrees with the direct formula to ~1e-15; tests/unit/amrd/test_perf_core.py).
"""
from __future__ import annotations

import weakref
from typing import NamedTuple

import numpy as np

from amrd.build.config import Build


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
    """Per-build constants, computed once per Build (docs/performance.md, fourth pass).

    Everything that is linear in the unit vectors zeta_s = e^{i theta_s} (s = 0 the head, 1..n the
    links) is one real matrix product of the interleaved (cos, sin) vector with `Mz`; its output,
    viewed as complex, holds these blocks (offsets o_*):
      pts  (3n+1): axis points, both contacts of every axis (2i: +, 2i+1: -) and the CoG, from p_h
      P    (n):    sum_{s<i} zeta_s (exclusive prefix over the links)
      T    (m):    -(zeta_h / 2 + P_{ridx r})
      U    (m):    c_r conj(zeta_{ridx r}), c_r = 2l (axis rows) or -2l i (wheel rows), so that
                   B[r, j] = b_off + Re(U_r (P_ridx - P_j)) and A[r, 2] = a2_off + Re(U_r T_r)
      A01  (m):    (A[r, 0], A[r, 1]) as one complex: -i zeta_r (axis rows), zeta_j (wheel rows)
      cE   (n):    conj(zeta_i) of the links (obstacle gradient)
      Pr   (m):    P_{ridx r}
      pc   (2n):   CoG - contact k (the stability margin's p - a)
    """

    ridx: np.ndarray  # (m,) axis index of row r: r for axis rows, j_k for wheel rows
    Lth: np.ndarray  # (n, n+1): theta = phi @ Lth + theta_h
    Mz: np.ndarray  # (2n+4, 2J): rows (cos, sin) interleaved of zeta_0..n, then x_h, y_h
    o_pts: int
    o_P: int
    o_T: int
    o_U: int
    o_A: int
    o_cE: int
    o_Pr: int
    o_pc: int
    a2_off: np.ndarray  # (m,)
    lower: np.ndarray  # (m, n) float, 1 where column j <= ridx(r)
    strict: np.ndarray  # (m, n) float, 1 where column j < ridx(r)
    b_off_lower: np.ndarray  # (m, n) b_off * lower
    b_right: np.ndarray  # (m, n_w): the constant rho columns, -r_w on the wheel diagonal
    Mg: np.ndarray  # (n, n) complex: -(2 [i >= s] - [i = s]): eta's dV/dtheta from the axis gradients
    Meta: np.ndarray  # (n, m): eta_j = l sum_{s >= j} dV/dtheta_s, zero rho columns
    Rv: np.ndarray  # (n, 2n+1): grounded axes -> valid contacts (2n) and their count
    cache: dict  # derived constants by key (e.g. the obstacle matrix tiled for k obstacles)


_CONSTS: "weakref.WeakKeyDictionary[Build, _Consts]" = weakref.WeakKeyDictionary()


def consts(build: Build) -> _Consts:
    c = _CONSTS.get(build)
    if c is None:
        c = _CONSTS[build] = _make_consts(build)
    return c


def _real_lin(Gz: np.ndarray, Gc: np.ndarray) -> np.ndarray:
    """Real (2S, 2J) matrix of z -> sum_s Gz[s, j] zeta_s + Gc[s, j] conj(zeta_s) on interleaved (cos, sin)."""
    S, J = Gz.shape
    M = np.zeros((2 * S, 2 * J))
    M[0::2, 0::2] = Gz.real + Gc.real
    M[1::2, 0::2] = -Gz.imag + Gc.imag
    M[0::2, 1::2] = Gz.imag + Gc.imag
    M[1::2, 1::2] = Gz.real - Gc.real
    return M


def _make_consts(build: Build) -> _Consts:
    n, n_w, l = build.n, build.n_w, build.l
    m = n + n_w
    ridx = np.concatenate((np.arange(n), build.wheel_axis)).astype(np.intp)
    wheel = np.arange(m) >= n
    S = n + 1  # zeta_0 = head, zeta_{1+i} = link i
    Lth = np.zeros((n, S))
    for i in range(n):
        Lth[: i + 1, i + 1] = 1.0
    blocks_z, blocks_c = [], []

    def block(J):
        gz, gc = np.zeros((S, J), complex), np.zeros((S, J), complex)
        blocks_z.append(gz)
        blocks_c.append(gc)
        return gz, gc

    # points (from p_h): axis_i = l zeta_h + l (2 sum_{s<i} zeta_s + zeta_i); contacts axis_i +- tread/2 i zeta_i
    ax = np.zeros((S, n), complex)
    ax[0, :] = l
    for i in range(n):
        ax[1: i + 1, i] = 2.0 * l
        ax[1 + i, i] = l
    gz, _ = block(3 * n + 1)
    gz[:, :n] = ax
    for i in range(n):
        off = np.zeros(S, complex)
        off[1 + i] = 0.5j * build.tread
        gz[:, n + 2 * i] = ax[:, i] + off
        gz[:, n + 2 * i + 1] = ax[:, i] - off
    ms = build.seg_mass
    total = build.head_mass + ms.sum()
    cg = ax @ ms
    cg[0] += 0.5 * l * build.head_mass
    cg[1:] -= build.cog_offset * ms
    gz[:, 3 * n] = cg / total
    gz, _ = block(n)  # P
    for i in range(n):
        gz[1: i + 1, i] = 1.0
    gz, _ = block(m)  # T = -(zeta_h / 2 + P_ridx)
    for r in range(m):
        gz[0, r] = -0.5
        gz[1: ridx[r] + 1, r] = -1.0
    _, gc = block(m)  # U = c_r conj(zeta_ridx)
    for r in range(m):
        gc[1 + ridx[r], r] = -2j * l if wheel[r] else 2.0 * l
    gz, _ = block(m)  # A01
    for r in range(m):
        gz[1 + ridx[r], r] = 1.0 if wheel[r] else -1j
    _, gc = block(n)  # cE
    for i in range(n):
        gc[1 + i, i] = 1.0
    gz, _ = block(m)  # Pr = P_ridx
    for r in range(m):
        gz[1: ridx[r] + 1, r] = 1.0
    gz, _ = block(2 * n)  # CoG - contacts (p_h cancels)
    gz[:] = blocks_z[0][:, 3 * n: 3 * n + 1] - blocks_z[0][:, n: 3 * n]
    Mz = _real_lin(np.concatenate(blocks_z, axis=1), np.concatenate(blocks_c, axis=1))
    Mz = np.concatenate((Mz, np.zeros((2, Mz.shape[1]))))  # + p_h (rows x_h, y_h) on the points block
    Mz[2 * S, 0: 2 * (3 * n + 1): 2] = 1.0
    Mz[2 * S + 1, 1: 2 * (3 * n + 1): 2] = 1.0
    sizes = [3 * n + 1, n, m, m, m, n, m, 2 * n]
    offs = np.concatenate(([0], np.cumsum(sizes)))
    a2_off = np.concatenate((np.full(n, -l), -build.l_w))
    lower = (np.arange(n)[None, :] <= ridx[:, None]).astype(float)
    b_off = np.concatenate((np.full(n, l), build.l_w))[:, None]
    b_right = np.zeros((m, n_w))
    b_right[n + np.arange(n_w), np.arange(n_w)] = -build.r_w
    ii = np.arange(n)
    Mg = -(2.0 * (ii[:, None] >= ii[None, :]) - np.eye(n)).astype(complex)
    Meta = np.zeros((n, m))
    Meta[:, :n] = l * (ii[:, None] >= ii[None, :])
    Rv = np.zeros((n, 2 * n + 1))
    Rv[ii, 2 * ii] = Rv[ii, 2 * ii + 1] = 1.0
    Rv[:, 2 * n] = 2.0
    return _Consts(ridx, Lth, Mz, *map(int, offs[:8]), a2_off, lower, (np.arange(n)[None, :] < ridx[:, None]) * 1.0, b_off * lower, b_right, Mg, Meta, Rv,
                   {})


class Frame(NamedTuple):
    """What one pose batch shares (every field has the full pose-batch shape): Z (..., n+1) complex
    e^{i theta} (head, links 1..n); L (..., 2J) real, the products with `consts(build).Mz`, and Lc the
    same viewed as complex, points already shifted by p_h. `E`, `P`, `axes` are the float views of before."""

    Z: np.ndarray
    L: np.ndarray
    Lc: np.ndarray  # L viewed as complex (..., J)

    @property
    def E(self) -> np.ndarray:
        """(..., n+1, 2) e(theta_h), e(theta_1..n)."""
        return self.Z.view(np.float64).reshape(self.Z.shape + (2,))

    def _block(self, o: int, k: int) -> np.ndarray:
        return self.L[..., 2 * o: 2 * (o + k)].reshape(self.L.shape[:-1] + (k, 2))

    @property
    def P(self) -> np.ndarray:
        """(..., n, 2) sum_{s<i} e(theta_s)."""
        n = self.Z.shape[-1] - 1
        return self._block(3 * n + 1, n)

    @property
    def axes(self) -> np.ndarray:
        """(..., n, 2) the wheel-axis points."""
        return self._block(0, self.Z.shape[-1] - 1)


def frame(build: Build, w: np.ndarray, phi: np.ndarray) -> Frame:
    """The shared trigonometry of a pose batch (see `Frame`). w (...,3), phi (...,n).

    One cumulative product (theta = theta_h + phi @ Lth), one complex exp, one real matrix product
    for every quantity linear in e(theta) and p_h (points, prefix sums, the rows of A and B).
    """
    k = consts(build)
    w = np.asarray(w, dtype=float)
    phi = np.asarray(phi, dtype=float)
    th = phi @ k.Lth + w[..., 2:3]
    n = build.n
    x = np.empty(th.shape[:-1] + (2 * n + 4,))  # [e^{i theta_0..n} interleaved, x_h, y_h]
    Z = x[..., : 2 * n + 2].view(np.complex128)
    np.exp(th * 1j, out=Z)
    x[..., 2 * n + 2:] = w[..., :2]
    L = x @ k.Mz
    return Frame(Z, L, L.view(np.complex128))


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
    return f._block(build.n, 2 * build.n)


def contact_points(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Both wheel contacts of every axis, at axis_i +- tread/2 e_perp(theta_i): (..., n, 2, 2)."""
    f = frame(build, w, phi)
    return contact_points_f(build, f).reshape(f.axes.shape[:-2] + (build.n, 2, 2))


def constraint_matrices_f(build: Build, f: Frame) -> tuple[np.ndarray, np.ndarray]:
    """A, B of eq (11) from a Frame (see `constraint_matrices` and `_Consts` for the blocks).

    B[r, j] = lower * b_off + strict * Re(U_r (P_ridx - P_j)), strict = (j < ridx): the difference is zero
    at j = ridx, and the strict mask keeps B's diagonal exactly b_off (l) whatever its rounding.
    """
    k = consts(build)
    n, m = build.n, k.ridx.shape[0]
    Lc = f.Lc
    P = Lc[..., k.o_P: k.o_P + n]
    U = Lc[..., k.o_U: k.o_U + m]
    batch = Lc.shape[:-1]
    A = np.empty(batch + (m, 3))
    A[..., :2] = f._block(k.o_A, m)
    np.add((U * Lc[..., k.o_T: k.o_T + m]).real, k.a2_off, out=A[..., 2])
    W = U[..., :, None] * (Lc[..., k.o_Pr: k.o_Pr + m, None] - P[..., None, :])  # (..., m, n)
    B = np.empty(batch + (m, m))
    Bl = B[..., :n]
    np.multiply(W.real, k.strict, out=Bl)  # the diagonal (j = ridx) is b_off exactly
    Bl += k.b_off_lower
    B[..., n:] = k.b_right
    return A, B


def constraint_matrices(build: Build, w: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A(theta), B(theta) of eq (11) for all wheels grounded.

    w (..., 3), phi (..., n)  ->  A (..., n+n_w, 3), B (..., n+n_w, n+n_w).
    Rows 0..n-1: no side slip of axis i (eqs 1, 5-7); rows n+k: rolling of active wheel k (eq 2, 8-10).
    Eq (10) is corrected per docs/design.md §Model (no `1 +` inside the brace).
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
