"""The control step compiled: one pose in one mode (`step_into`), called directly for the tick's single pose
(`step_one`) and as a numba gufunc broadcast over any leading axes (`step`).

`step_into` computes what `control_step` returns — eq (11) A, B (eq 10 corrected, docs/design.md §Model), the main
task v (eqs 18, 22), the obstacle cost V (29) and its gradient eta (20), the input u of eq (21) (smooth)
or (17) (previous), w_dot (eq 16 with the Tikhonov floor), the singularity measure s and the static
stability margin (docs/design.md §Modes) — for one (pose, mode) pair; numpy's gufunc machinery (`step`) broadcasts it
over the leading axes exactly as the numpy functions do (w (3,) with rows (N, m): one pose in N modes).
It is the one implementation behind `control_step` for the tick, the simulator and the selector's
prediction (docs/performance.md, fifth pass). The numpy functions of amrd.model and amrd.control
(`frame`, `constraint_matrices_f`, `obstacle_terms_f`, `control_law_w`, `stability_margin_f`) are the
same equations written for numpy: the reference this kernel is tested against (tests/unit/amrd/test_kernel.py),
and the path `control_step` takes with AMRD_KERNEL=numpy (control.step chooses; this module needs numba).

Why compiled: at batch size 1 the numpy step is ~105 calls of ~1 us each (p50 ~110 us, p99 ~250 us on
the bench VM); this is one call (`amrd bench` reports both, the figures that justify numba).

Conventions as in amrd.model.kinematics: 0-based, zeta_0 = e^{i theta_h}, zeta_{1+i} = e^{i theta_i}.
Every solve is written for the structure it has: B is lower triangular with the exact diagonal l on
the axis rows and -r_w on the wheel rows (eq 12), so x = B^{-1} y is forward substitution and the null
space of B_sigma is spanned by B^{-1} e_r of the p lifted rows r: the projection (I - B_sigma^+ B_sigma)
of eq (19) and the pseudo-inverse of eq (18) need a p x p system (N^T N, Cholesky), not the m x m
B_sigma B_sigma^T of the numpy path — O(p m^2) work instead of O(m^3). G3 + eps I is symmetric positive
definite (Cholesky), G3 is 3 x 3 symmetric (closed-form eigenvalues).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from amrd.control.cost import D_FLOOR
from amrd.control.kernel_lock import CacheLock, cache_writable

# held from here to the end of this module: the decorations below compile or load the cache (kernel_lock.py)
_cache_lock = CacheLock(__file__).acquire()


def _probe():  # pragma: no cover - never called, only decorated
    return 0


CACHE = cache_writable(_probe)  # numba's cache beside this file (or NUMBA_CACHE_DIR) writable
jit = numba.njit(cache=CACHE, error_model="numpy")


@jit
def frame(w, phi, prm, ms, zr, zi, px, py, ax, ay, cx, cy):
    """zeta (n+1), the prefix sums P_i = sum_{j<i} zeta_{1+j}, the axis points, the contacts
    (2i: +, 2i+1: -) and the CoG (returned)."""
    n = phi.shape[0]
    l, tread, m_h, c_off = prm[0], prm[1], prm[3], prm[4]
    th = w[2]
    zr[0] = math.cos(th)
    zi[0] = math.sin(th)
    for i in range(n):
        th += phi[i]
        zr[i + 1] = math.cos(th)
        zi[i + 1] = math.sin(th)
    sx = 0.0
    sy = 0.0
    hx = w[0] + l * zr[0]
    hy = w[1] + l * zi[0]
    gx = m_h * (w[0] + 0.5 * l * zr[0])  # CoG numerator: head mass at p_h + l/2 e(theta_h)
    gy = m_h * (w[1] + 0.5 * l * zi[0])
    mt = m_h
    h2 = 0.5 * tread
    for i in range(n):
        px[i] = sx
        py[i] = sy
        ax[i] = hx + 2.0 * l * sx + l * zr[i + 1]  # axis_i = p_h + l zeta_h + 2l P_i + l zeta_i
        ay[i] = hy + 2.0 * l * sy + l * zi[i + 1]
        cx[2 * i] = ax[i] - h2 * zi[i + 1]  # axis_i +- tread/2 e_perp(theta_i)
        cy[2 * i] = ay[i] + h2 * zr[i + 1]
        cx[2 * i + 1] = ax[i] + h2 * zi[i + 1]
        cy[2 * i + 1] = ay[i] - h2 * zr[i + 1]
        gx += ms[i] * (ax[i] - c_off * zr[i + 1])  # segment i's mass at axis_i - cog_offset e(theta_i)
        gy += ms[i] * (ay[i] - c_off * zi[i + 1])
        mt += ms[i]
        sx += zr[i + 1]
        sy += zi[i + 1]
    return gx / mt, gy / mt

@jit
def posed_frame(w, phi, prm, ms):
    """`frame` into fresh arrays: zeta (zr, zi), prefix sums (px, py), axis points (ax, ay), contacts (cx, cy)
    and the CoG (gx, gy) of one pose: what `step_into` and `margin_one` both start from."""
    n = phi.shape[0]
    zr = np.empty(n + 1)
    zi = np.empty(n + 1)
    px = np.empty(n)
    py = np.empty(n)
    ax = np.empty(n)
    ay = np.empty(n)
    cx = np.empty(2 * n)
    cy = np.empty(2 * n)
    gx, gy = frame(w, phi, prm, ms, zr, zi, px, py, ax, ay, cx, cy)
    return zr, zi, px, py, ax, ay, cx, cy, gx, gy


@jit
def constraints(n, wax, lw, prm, zr, zi, px, py, A, B):
    """A (m, 3), B (m, m) of eq (11) (docs/design.md §Model): row r < n no side slip of axis r, row n+k rolling
    of wheel k on axis wax[k]. With U_r = c_r conj(zeta_ridx) (c = 2l, or -2l i on wheel rows):
    A[r, 2] = a2_r + Re(U_r T_r), T_r = -(zeta_h / 2 + P_ridx); B[r, j] = b_r + Re(U_r (P_ridx - P_j))
    for j < ridx, b_r on the diagonal j = ridx, 0 above; B[n+k, n+k] = -r_w."""
    l, r_w = prm[0], prm[2]
    m = A.shape[0]
    for r in range(m):
        wheel = r >= n
        q = wax[r - n] if wheel else r
        c = zr[q + 1]
        s = zi[q + 1]
        tx = -(0.5 * zr[0] + px[q])
        ty = -(0.5 * zi[0] + py[q])
        if wheel:
            A[r, 0] = c
            A[r, 1] = s
            A[r, 2] = -lw[r - n] + 2.0 * l * (c * ty - s * tx)  # 2l Im(conj(zeta) T)
            b = lw[r - n]
        else:
            A[r, 0] = s  # -i zeta
            A[r, 1] = -c
            A[r, 2] = -l + 2.0 * l * (c * tx + s * ty)  # 2l Re(conj(zeta) T)
            b = l
        for j in range(m):
            B[r, j] = 0.0
        for j in range(q):
            dx = px[q] - px[j]
            dy = py[q] - py[j]
            B[r, j] = b + 2.0 * l * ((c * dy - s * dx) if wheel else (c * dx + s * dy))
        B[r, q] = b
        if wheel:
            B[r, r] = -r_w

@jit
def obstacle_terms(n, m, l, obs, zr, zi, ax, ay, eta, body):
    """V = sum 1/d_ik (eq 29) over the segments and the obstacles, d_min, and eta_j = dV/dphi_j
    (eq 20): eta_j = l sum_{s>=j} Im(conj(zeta_s) h_s), h_s = 2 sum_{i>=s} g_i - g_s + sum_k t_sk g_sk,
    g_ik = -(c_ik - o_k) / (|c_ik - o_k| d_ik^2) with d_ik = |c_ik - o_k| - r_k (obs[k, 2] when obs has
    three columns, else 0), both floored at D_FLOOR. c_ik = p_i (t = 0) or, with body, the closest point
    p_i + t_ik l zeta_i of segment i's centre line, t_ik in [-1, 1] (control.cost.obstacle_terms_f).
    -> V, d_min; fills eta (m)."""
    V = 0.0
    d_min = np.inf
    for j in range(m):
        eta[j] = 0.0
    if obs.shape[0] == 0:
        return V, d_min
    has_r = obs.shape[1] > 2
    suf_x = 0.0  # sum_{i > s} g_i, from the tail
    suf_y = 0.0
    acc = 0.0  # sum_{s >= j} dV/dtheta_s, from the tail
    for s in range(n - 1, -1, -1):
        gx = 0.0
        gy = 0.0
        tgx = 0.0  # sum_k t_sk g_sk
        tgy = 0.0
        c = zr[s + 1]
        sn = zi[s + 1]
        for k in range(obs.shape[0]):
            dx = ax[s] - obs[k, 0]
            dy = ay[s] - obs[k, 1]
            t = 0.0
            if body:
                t = -(c * dx + sn * dy) / l
                if t > 1.0:
                    t = 1.0
                elif t < -1.0:
                    t = -1.0
                dx += t * l * c
                dy += t * l * sn
            dc = math.hypot(dx, dy)
            if dc < D_FLOOR:
                dc = D_FLOOR
            d = dc - obs[k, 2] if has_r else dc
            if d < D_FLOOR:
                d = D_FLOOR
            V += 1.0 / d
            if d < d_min:
                d_min = d
            d3 = dc * d * d
            gx -= dx / d3
            gy -= dy / d3
            tgx -= t * dx / d3
            tgy -= t * dy / d3
        hx = 2.0 * suf_x + gx + tgx  # 2 sum_{i>=s} g_i - g_s + sum_k t_sk g_sk
        hy = 2.0 * suf_y + gy + tgy
        suf_x += gx
        suf_y += gy
        acc += c * hy - sn * hx
        eta[s] = l * acc
    if V != V:  # a NaN pose: NaN, never a distance
        d_min = np.nan
    return V, d_min

@jit
def solve_B(n, l, r_w, B, y, x):
    """x = B^{-1} y by forward substitution on the triangular B (eq 12)."""
    m = B.shape[0]
    for i in range(n):
        acc = y[i]
        for j in range(i):
            acc -= B[i, j] * x[j]
        x[i] = acc / l
    for r in range(n, m):
        acc = y[r]
        for j in range(n):
            acc -= B[r, j] * x[j]
        x[r] = acc / -r_w

@jit
def cholesky_solve(G, L, b, x):
    """G x = b for a symmetric positive definite G (m, m), L (m, m) scratch."""
    m = G.shape[0]
    for i in range(m):
        for j in range(i + 1):
            acc = G[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    for i in range(m):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * x[k]
        x[i] = acc / L[i, i]
    for i in range(m - 1, -1, -1):
        acc = x[i]
        for k in range(i + 1, m):
            acc -= L[k, i] * x[k]
        x[i] = acc / L[i, i]

@jit
def null_part(N, M, L, b, y, x, c, out):
    """out += c N (N^T N)^{-1} N^T x: c times the part of x in the null space spanned by the rows of N
    (p, m); M = N N^T (p, p) already formed, L, b, y (p) scratch. Reads x before writing out."""
    p, m = N.shape
    for i in range(p):
        acc = 0.0
        for j in range(m):
            acc += N[i, j] * x[j]
        b[i] = acc
    cholesky_solve(M, L, b, y)
    for j in range(m):
        acc = 0.0
        for i in range(p):
            acc += N[i, j] * y[i]
        out[j] += c * acc


@jit
def eig3_minmax(G):
    """Smallest and largest eigenvalue of a symmetric 3 x 3 matrix, in closed form (trigonometric:
    lambda = q + 2 p cos(phi + 2 pi k / 3) of the deviator B = (G - q I) / p); absolute error ~1e-16 of
    the largest, as LAPACK's."""
    q = (G[0, 0] + G[1, 1] + G[2, 2]) / 3.0
    a00 = G[0, 0] - q
    a11 = G[1, 1] - q
    a22 = G[2, 2] - q
    off = G[0, 1] * G[0, 1] + G[0, 2] * G[0, 2] + G[1, 2] * G[1, 2]
    p2 = (a00 * a00 + a11 * a11 + a22 * a22 + 2.0 * off) / 6.0
    if not p2 > 0.0:  # a multiple of the identity (or NaN)
        return q, q
    p = math.sqrt(p2)
    det = (a00 * (a11 * a22 - G[1, 2] * G[1, 2]) - G[0, 1] * (G[0, 1] * a22 - G[1, 2] * G[0, 2])
           + G[0, 2] * (G[0, 1] * G[1, 2] - a11 * G[0, 2]))
    r = min(max(det / (2.0 * p2 * p), -1.0), 1.0)  # det(B) / 2 in [-1, 1]
    phi = math.acos(r) / 3.0
    hi = q + 2.0 * p * math.cos(phi)
    lo = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return lo, hi


@jit
def hull_margin(cx, cy, valid, p_x, p_y, hx, hy, order):
    """Signed distance of p inside the convex hull of the valid contacts (model.stability.hull_margin):
    the minimum over the counter-clockwise hull edges of e x (p - a) / |e|; -inf when the valid points
    span no polygon (fewer than three hull vertices: collinear, one axis, none); NaN for a NaN pose.
    Monotone chain."""
    if not (math.isfinite(p_x) and math.isfinite(p_y)):
        return np.nan  # a NaN pose is never stable (every comparison with NaN is False)
    K = 0
    for i in range(cx.shape[0]):
        if valid[i]:
            j = K  # insertion sort by (x, y)
            while j > 0 and (cx[order[j - 1]] > cx[i] or (cx[order[j - 1]] == cx[i] and cy[order[j - 1]] > cy[i])):
                order[j] = order[j - 1]
                j -= 1
            order[j] = i
            K += 1
    if K < 3:
        return -np.inf
    h = 0
    for pas in range(2):  # lower hull, then upper hull
        start = h
        for t in range(K):
            i = order[t] if pas == 0 else order[K - 1 - t]
            while h >= start + 2 and (hx[h - 1] - hx[h - 2]) * (cy[i] - hy[h - 2]) - (hy[h - 1] - hy[h - 2]) * (cx[i] - hx[h - 2]) <= 0.0:
                h -= 1
            hx[h] = cx[i]
            hy[h] = cy[i]
            h += 1
        h -= 1  # the last point of each chain starts the other one
    if h < 3:
        return -np.inf
    best = np.inf
    for v in range(h):
        ex = hx[(v + 1) % h] - hx[v]
        ey = hy[(v + 1) % h] - hy[v]
        d = (ex * (p_y - hy[v]) - ey * (p_x - hx[v])) / max(math.hypot(ex, ey), 1e-300)
        best = min(best, d)
    return best

@jit
def main_task(w, w_d, wd_dot, prm, v):
    """v = wd_dot - K (w - w_d), the angle error wrapped (eqs 18, 22)."""
    for i in range(3):
        err = w[i] - w_d[i]
        if i == 2:
            err = math.pi - ((math.pi - err) % (2.0 * math.pi))
        v[i] = wd_dot[i] - prm[5 + i] * err


@jit
def grounded_gram(A, rows, G3):
    """G3 = A_sigma^T A_sigma over the grounded rows; returns s = sigma_min / sigma_max of A_sigma."""
    m = A.shape[0]
    for r in range(m):
        if rows[r]:
            for i in range(3):
                for j in range(3):
                    G3[i, j] += A[r, i] * A[r, j]
    lo, hi = eig3_minmax(G3)
    return math.sqrt(max(lo, 0.0) / max(hi, 1e-300))


@jit
def particular_input(n, l, r_w, ctrl, A, B, rows, v, u):
    """u = B^{-1} A v: u_tilde of eq (22) (smooth, the same in every mode), or (previous) a particular
    solution of B_sigma u = A_sigma v, B^{-1} of (A v) with the lifted rows 0."""
    m = rows.shape[0]
    Av = np.empty(m)
    for r in range(m):
        Av[r] = A[r, 0] * v[0] + A[r, 1] * v[1] + A[r, 2] * v[2]
    if ctrl == 0:
        solve_B(n, l, r_w, B, Av, u)
    else:
        y = np.empty(m)
        for r in range(m):
            y[r] = Av[r] if rows[r] else 0.0
        solve_B(n, l, r_w, B, y, u)


@jit
def null_space_terms(n, l, r_w, ctrl, kap, B, rows, p, eta, u):
    """The null space of B_sigma, N = B^{-1} E_lifted (B is invertible), for the p lifted rows, so that
    (I - B_sigma^+ B_sigma) x = N (N^T N)^{-1} N^T x: p x p systems instead of m x m (eq 19). Previous
    (ctrl 1): u_hat = B_sigma^+ A_sigma v (eq 18), u minus its null-space part; then + kappa (I -
    B_sigma^+ B_sigma) eta (eqs 17, 21)."""
    m = rows.shape[0]
    N = np.empty((p, m))  # rows: the basis vectors
    e = np.zeros(m)
    k = 0
    for r in range(m):
        if not rows[r]:
            e[r] = 1.0
            solve_B(n, l, r_w, B, e, N[k])
            e[r] = 0.0
            k += 1
    M = np.empty((p, p))
    for i in range(p):
        for j in range(i + 1):
            acc = 0.0
            for c in range(m):
                acc += N[i, c] * N[j, c]
            M[i, j] = acc
            M[j, i] = acc
    L = np.empty((p, p))
    b = np.empty(p)
    y = np.empty(p)
    if ctrl == 1:
        null_part(N, M, L, b, y, u, -1.0, u)
    if kap != 0.0:
        null_part(N, M, L, b, y, eta, kap, u)


@jit
def head_rate(G3, v, w_dot):
    """(G3 + eps I) w_dot = G3 v (control_law_w: A_sigma w_dot = A_sigma v in least squares)."""
    eps = 1e-12 * (G3[0, 0] + G3[1, 1] + G3[2, 2] + 1e-12)
    Ge = np.empty((3, 3))
    b3 = np.empty(3)
    for i in range(3):
        for j in range(3):
            Ge[i, j] = G3[i, j]
        Ge[i, i] += eps
        b3[i] = G3[i, 0] * v[0] + G3[i, 1] * v[1] + G3[i, 2] * v[2]
    L3 = np.empty((3, 3))
    cholesky_solve(Ge, L3, b3, w_dot)


@jit
def support_margin(n, rows, cx, cy, gx, gy):
    """The static stability margin: the centre of gravity (gx, gy) in the hull of the grounded axes'
    wheel contacts (cx, cy), two per axis."""
    valid = np.empty(2 * n, dtype=np.bool_)
    for i in range(n):
        valid[2 * i] = rows[i]
        valid[2 * i + 1] = rows[i]
    hx = np.empty(4 * n + 2)
    hy = np.empty(4 * n + 2)
    order = np.empty(2 * n, dtype=np.int64)
    return hull_margin(cx, cy, valid, gx, gy, hx, hy, order)


@jit
def step_into(w, phi, rows, w_d, wd_dot, obs, kap, ctrl, flags, prm, wax, lw, ms, u, w_dot, out):
    """One control update (control_step) for one pose in one mode, into u (m), w_dot (3) and out (4) =
    [s, V, d_min, margin]: ctrl 0 smooth (eq 21), 1 previous (eq 17); flags bit 0: the stability margin, bit
    1: w_dot, bit 2: d_ik from the segments' centre lines (control.obstacle_distance body) instead of the
    axis points. prm = [l, tread, r_w, head_mass, cog_offset, K_x, K_y, K_theta]. The gufunc `step` broadcasts
    it over leading axes; `step_one` calls it for the tick's single pose."""
    n = phi.shape[0]
    m = rows.shape[0]
    l, r_w = prm[0], prm[2]
    zr, zi, px, py, ax, ay, cx, cy, gx, gy = posed_frame(w, phi, prm, ms)
    A = np.empty((m, 3))
    B = np.empty((m, m))
    constraints(n, wax, lw, prm, zr, zi, px, py, A, B)
    v = np.empty(3)
    main_task(w, w_d, wd_dot, prm, v)
    eta = np.empty(m)
    V, d_min = obstacle_terms(n, m, l, obs, zr, zi, ax, ay, eta, (flags & 4) != 0)
    out[1] = V
    out[2] = d_min
    G3 = np.zeros((3, 3))
    out[0] = grounded_gram(A, rows, G3)
    particular_input(n, l, r_w, ctrl, A, B, rows, v, u)
    p = 0
    for r in range(m):
        p += 0 if rows[r] else 1
    if p > 0 and (ctrl == 1 or kap != 0.0):
        null_space_terms(n, l, r_w, ctrl, kap, B, rows, p, eta, u)
    if flags & 2:
        head_rate(G3, v, w_dot)
    else:
        for i in range(3):
            w_dot[i] = np.nan
    out[3] = support_margin(n, rows, cx, cy, gx, gy) if flags & 1 else np.nan


_F1 = numba.types.Array(numba.float64, 1, "A", readonly=True)  # any 1-D float64 array (writable ones convert)
_F2 = numba.types.Array(numba.float64, 2, "A", readonly=True)
_B1 = numba.types.Array(numba.boolean, 1, "A", readonly=True)
_I1 = numba.types.Array(numba.int64, 1, "A", readonly=True)
_OUT = numba.types.Array(numba.float64, 1, "C")


# compiled at import for the one signature the tick uses (as the gufunc is): never lazily inside a tick
@numba.njit(numba.types.Tuple((_OUT, _OUT, _OUT))(_F1, _F1, _B1, _F1, _F1, _F2, numba.float64, numba.int64,
                                                  numba.int64, _F1, _I1, _F1, _F1), cache=CACHE, error_model="numpy")
def step_one(w, phi, rows, w_d, wd_dot, obs, kap, ctrl, flags, prm, wax, lw, ms):
    """`step_into` for one pose in one mode (1-D arrays, obs (k, 2 or 3)) -> u (m,), w_dot (3,), out (4,) =
    [s, V, d_min, margin]: one compiled call from Python, without the gufunc's broadcasting machinery (which
    costs more than the step itself at batch size 1)."""
    u = np.empty(rows.shape[0])
    w_dot = np.empty(3)
    out = np.empty(4)
    step_into(w, phi, rows, w_d, wd_dot, obs, kap, ctrl, flags, prm, wax, lw, ms, u, w_dot, out)
    return u, w_dot, out


@numba.njit(numba.types.Tuple((_OUT, _OUT, _OUT))(_F1, _F1, _B1, _F1, _F1, _F2, numba.float64, numba.int64,
                                                  numba.int64, _F1, _I1, _F1, _F1, _B1), cache=CACHE, error_model="numpy")
def step_one_early(w, phi, rows, w_d, wd_dot, obs, kap, ctrl, flags, prm, wax, lw, ms, grounded2):
    """`step_one` and, of the same pose, the margin with the axes `grounded2` (n,) bool on the ground
    (`margin_one`'s): the lift sequence's early-lift check in the law's compiled call -> u, w_dot, out (5,) =
    [s, V, d_min, margin, margin of grounded2]."""
    u = np.empty(rows.shape[0])
    w_dot = np.empty(3)
    out = np.empty(5)
    step_into(w, phi, rows, w_d, wd_dot, obs, kap, ctrl, flags, prm, wax, lw, ms, u, w_dot, out)
    zr, zi, px, py, ax, ay, cx, cy, gx, gy = posed_frame(w, phi, prm, ms)
    out[4] = support_margin(phi.shape[0], grounded2, cx, cy, gx, gy)
    return u, w_dot, out


@numba.njit(numba.float64(_F1, _F1, _B1, _F1, _F1), cache=CACHE, error_model="numpy")
def margin_one(w, phi, grounded, prm, ms):
    """The static stability margin alone (`step_into`'s, flags bit 0) of one pose with the axes `grounded`
    (n,) bool: the CoG in the hull of their wheel contacts (model.stability.stability_margin)."""
    n = phi.shape[0]
    zr, zi, px, py, ax, ay, cx, cy, gx, gy = posed_frame(w, phi, prm, ms)
    return support_margin(n, grounded, cx, cy, gx, gy)


@numba.guvectorize(
    ["void(float64[:], float64[:], boolean[:], float64[:], float64[:], float64[:, :], float64, int64, int64,"
     " float64[:], int64[:], float64[:], float64[:],"
     " float64[:], float64[:], float64[:], float64[:], float64[:], float64[:])"],
    "(d),(n),(m),(d),(d),(k,c),(),(),(),(p),(nw),(nw),(n)->(m),(d),(),(),(),()",
    nopython=True, cache=CACHE)
def step(w, phi, rows, w_d, wd_dot, obs, kap, ctrl, flags, prm, wax, lw, ms, u, w_dot, s_out, V_out, dmin_out, margin_out):
    """`step_into` broadcast over any leading axes (numpy's gufunc machinery): one pose in N modes, N poses."""
    out = np.empty(4)
    step_into(w, phi, rows, w_d, wd_dot, obs, kap, ctrl, flags, prm, wax, lw, ms, u, w_dot, out)
    s_out[0] = out[0]
    V_out[0] = out[1]
    dmin_out[0] = out[2]
    margin_out[0] = out[3]


class KernelConsts:
    """The build's constants as the kernel takes them (cached per Build in control.step)."""

    __slots__ = ("prm", "wax", "lw", "ms", "dist_flag")

    def __init__(self, build):
        K = np.asarray(build.K, dtype=float).reshape(3)
        self.prm = np.array([build.l, build.tread, build.r_w, build.head_mass, build.cog_offset, *K], dtype=float)
        self.wax = np.asarray(build.wheel_axis, dtype=np.int64).reshape(-1)
        self.lw = np.asarray(build.l_w, dtype=float).reshape(-1)
        self.ms = np.asarray(build.seg_mass, dtype=float).reshape(-1)
        self.dist_flag = 4 if build.control.obstacle_distance == "body" else 0  # step's flags bit 2


_cache_lock.release()  # every compiled function of this module is decorated: the cache is whole
