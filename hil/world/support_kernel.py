"""The support's per-substep arithmetic compiled (numba): the contact points and the centre of mass of the
chain's shape, the rows A_c = (1, x_c, y_c) of the contact-spring equilibrium, the release / put-back decision
of its unilateral iteration, and the support margin of G inside the hull of the contacts.

Every function computes what its reference in `hil.world.support` / `hil.world.plant` computes, in the same
order, with the same IEEE operations (+ - * /, rint, hypot of the C library; no fused multiply-add, no
reassociation), so the results are equal bit for bit (tests/hil/test_support_kernel.py compares them over random
shapes). What stays in numpy: the 3 x 3 normal matrix, its least-squares solve and the compressions A q (BLAS
and LAPACK, whose summation order is the library's), called by `hil.world.support.contact_loads_rows`.

The functions carry their signatures: numba compiles them (or loads its cache, beside this file) when this
module is imported, once per process; scripts/make-test.sh imports it before the tests.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import types as nt

from amrd.control.kernel_lock import CacheLock, cache_writable

# held from here to the end of this module: the decorations below compile or load the cache
_cache_lock = CacheLock(__file__).acquire()


def _probe():  # pragma: no cover - never called, only decorated
    return 0


CACHE = cache_writable(_probe)  # numba's cache beside this file (or NUMBA_CACHE_DIR) writable

F1 = nt.float64[::1]
F2 = nt.float64[:, ::1]
I1 = nt.int64[::1]
B1 = nt.boolean[::1]


@numba.njit(nt.void(F2, nt.float64, nt.float64, nt.float64, nt.float64, I1, F1, nt.float64, nt.float64, F1,
                    nt.float64, F2, F1, F2), cache=CACHE, error_model="numpy")
def shape_into(poses, hx, hy, hc, hs, axis, lateral, l, cog_offset, masses, mass_total, pts, com, rows):
    """From the axes' poses (n, 4) = (x, y, cos theta, sin theta) and the head's (x, y, cos theta_h, sin theta_h):
    the contact points pts (K, 2) (`WheelContacts.point_list`: (x - sin theta l_y, y + cos theta l_y)), the centre
    of mass com (2,) (`Plant.centre_of_mass`: the head's mass at p_h + l/2 e(theta_h), segment i's at
    axis_i - cog_offset e(theta_i), weighted, summed in chain order, over the total mass) and the equilibrium's
    rows (K, 3) = (1, pts - com) (`contact_loads`)."""
    n = poses.shape[0]
    gx = (hx + 0.5 * l * hc) * masses[0]
    gy = (hy + 0.5 * l * hs) * masses[0]
    for i in range(n):
        gx += (poses[i, 0] - cog_offset * poses[i, 2]) * masses[i + 1]
        gy += (poses[i, 1] - cog_offset * poses[i, 3]) * masses[i + 1]
    gx = gx / mass_total
    gy = gy / mass_total
    com[0] = gx
    com[1] = gy
    for c in range(axis.shape[0]):
        j = axis[c]
        ly = lateral[c]
        x = poses[j, 0] - poses[j, 3] * ly
        y = poses[j, 1] + poses[j, 2] * ly
        pts[c, 0] = x
        pts[c, 1] = y
        rows[c, 0] = 1.0
        rows[c, 1] = x - gx
        rows[c, 2] = y - gy


@numba.njit(nt.int64(B1, B1, F1, F1, nt.float64, F1), cache=CACHE, error_model="numpy")
def settle(on, cand, k, d, weight, f):
    """One decision of the unilateral iteration (`contact_loads`), after the compressions d (K,) of the set `on`:
    f = k d on the set, 0 off it; the most tensile contact released (returns 1; 2 when that empties the set), else
    the most compressed released candidate put back (1), else done (0). `on` is updated in place."""
    K = k.shape[0]
    fmin = 0.0
    imin = 0
    for c in range(K):  # f, its least value and the first contact that has it (np.min, np.argmin)
        v = k[c] * d[c] if on[c] else 0.0
        f[c] = v
        if c == 0 or v < fmin:
            fmin = v
            imin = c
    if fmin < -1e-9 * weight:
        on[imin] = False
        for c in range(K):
            if on[c]:
                return 1
        return 2
    best = -math.inf
    ib = -1
    for c in range(K):
        if cand[c] and not on[c] and d[c] > 1e-12:
            if ib < 0 or d[c] > best:
                best = d[c]
                ib = c
    if ib >= 0:
        on[ib] = True
        return 1
    return 0


@numba.njit(nt.Tuple((F2, F2))(F2, F1, B1), cache=CACHE, error_model="numpy")
def active_rows(rows, k, on):
    """(rows[on], rows[on] * k[on, None]): the rows of the contacts in the set and the same weighted by their
    stiffness, both (K_on, 3) C-ordered as numpy's indexing and product make them."""
    m = 0
    for c in range(on.shape[0]):
        if on[c]:
            m += 1
    Ao = np.empty((m, 3))
    B = np.empty((m, 3))
    j = 0
    for c in range(on.shape[0]):
        if on[c]:
            kc = k[c]
            for i in range(3):
                v = rows[c, i]
                Ao[j, i] = v
                B[j, i] = v * kc
            j += 1
    return Ao, B


@numba.njit(nt.Tuple((F1, F1))(F2, B1), cache=CACHE, error_model="numpy")
def sorted_points(pts, use):
    """The points pts[use] as `hull_list` takes them: rounded to 1e-12 (np.round(., 12): rint(x 10^12) / 10^12),
    sorted (x, then y), duplicates dropped: (xs, ys)."""
    m = 0
    for c in range(use.shape[0]):
        if use[c]:
            m += 1
    px = np.empty(m)
    py = np.empty(m)
    j = 0
    for c in range(use.shape[0]):
        if use[c]:
            x = np.rint(pts[c, 0] * 1e12) / 1e12
            y = np.rint(pts[c, 1] * 1e12) / 1e12
            # insertion in (x, y) order; an equal point is dropped
            i = j
            dup = False
            while i > 0:
                ux = px[i - 1]
                uy = py[i - 1]
                if ux == x and uy == y:
                    dup = True
                    break
                if ux < x or (ux == x and uy < y):
                    break
                i -= 1
            if dup:
                continue
            for t in range(j, i, -1):
                px[t] = px[t - 1]
                py[t] = py[t - 1]
            px[i] = x
            py[i] = y
            j += 1
    return px[:j].copy(), py[:j].copy()


@numba.njit(nt.Tuple((F1, F1))(F1, F1), cache=CACHE, error_model="numpy")
def hull_of(px, py):
    """The monotone chain of the sorted points (px, py), counter-clockwise, the cross product <= 1e-15 dropped, as
    `hull_list` makes it: (hx, hy)."""
    m = px.shape[0]
    hx = np.empty(2 * m)
    hy = np.empty(2 * m)
    nl = 0  # lower hull
    for i in range(m):
        while nl >= 2 and ((hx[nl - 1] - hx[nl - 2]) * (py[i] - hy[nl - 2])
                           - (hy[nl - 1] - hy[nl - 2]) * (px[i] - hx[nl - 2])) <= 1e-15:
            nl -= 1
        hx[nl] = px[i]
        hy[nl] = py[i]
        nl += 1
    lo = nl - 1  # the lower hull without its last point
    ux = np.empty(m)  # upper hull, after the lower one's points (without its last)
    uy = np.empty(m)
    nu = 0
    for i in range(m - 1, -1, -1):
        while nu >= 2 and ((ux[nu - 1] - ux[nu - 2]) * (py[i] - uy[nu - 2])
                           - (uy[nu - 1] - uy[nu - 2]) * (px[i] - ux[nu - 2])) <= 1e-15:
            nu -= 1
        ux[nu] = px[i]
        uy[nu] = py[i]
        nu += 1
    h = lo
    for i in range(nu - 1):
        hx[h] = ux[i]
        hy[h] = uy[i]
        h += 1
    return hx[:h].copy(), hy[:h].copy()


@numba.njit(nt.float64(F2, B1, nt.float64, nt.float64), cache=CACHE, error_model="numpy")
def margin_inside(pts, use, gx, gy):
    """`support_margin` of g = (gx, gy) over the points pts[use] when g is inside their hull (>= 0); NaN otherwise
    (g outside, or fewer than three hull points: the caller takes the reference's distance to the boundary)."""
    px, py = sorted_points(pts, use)
    if px.shape[0] < 3:
        return np.nan
    hx, hy = hull_of(px, py)
    h = hx.shape[0]
    if h < 3:
        return np.nan
    inside = math.inf
    for i in range(h):
        ax = hx[i]
        ay = hy[i]
        b = i + 1 if i + 1 < h else 0
        ex = hx[b] - ax
        ey = hy[b] - ay
        v = (ex * (gy - ay) - ey * (gx - ax)) / np.hypot(ex, ey)
        if i == 0 or v < inside:
            inside = v
    if inside >= 0.0:
        return inside
    return np.nan


try:  # the gufunc behind np.linalg.lstsq (LAPACK's dgelsd), called without its wrapper's checks and copies
    from numpy.linalg import _umath_linalg

    GELSD = _umath_linalg.lstsq
except (ImportError, AttributeError):  # pragma: no cover - another numpy: its public lstsq
    GELSD = None


def _svd_failed(err, flag):
    raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")


def lstsq3(M: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """`np.linalg.lstsq(M, rhs, rcond=1e-12)[0]` of a 3 x 3 M and rhs (3,): the same LAPACK call under the same
    floating-point error handling, the same solution."""
    if GELSD is None:
        return np.linalg.lstsq(M, rhs, rcond=1e-12)[0]
    with np.errstate(call=_svd_failed, invalid="call", over="ignore", divide="ignore", under="ignore"):
        x = GELSD(M, rhs[:, None], 1e-12, signature="ddd->ddid")[0]
    return x[:, 0]


def contact_loads_rows(rows: np.ndarray, k: np.ndarray, weight: float) -> np.ndarray:
    """`hil.world.support.contact_loads` from its rows (K, 3) = (1, points - g) (`shape_into`): the same normal
    matrices (numpy's product of `active_rows`), solves (`lstsq3`) and compressions (numpy), each iteration's
    decision by `settle`."""
    K = len(k)
    f = np.zeros(K)
    cand = k > 0.0
    if not np.count_nonzero(cand) or weight <= 0.0:
        return f
    rhs = np.array([weight, 0.0, 0.0])
    on = cand.copy()
    for _ in range(4 * K):
        Ao, B = active_rows(rows, k, on)
        q = lstsq3(Ao.T @ B, rhs)
        if settle(on, cand, k, rows @ q, weight, f) != 1:
            break
    return np.maximum(f, 0.0)


_cache_lock.release()  # every compiled function of this module is decorated: the cache is whole
