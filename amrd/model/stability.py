"""Static stability: the centre of gravity inside the support polygon of the grounded contacts (docs/design.md §Modes).

margin > 0: the CoG is inside the convex hull of the grounded wheel contacts, by that distance [m].
margin <= 0: outside (or on the boundary, or fewer than two non-collinear contacts).
"""
from __future__ import annotations

import numpy as np

from amrd.build.config import Build
from amrd.model.kinematics import Frame, consts, frame

# A point whose neighbours span an angle closer to pi than this is treated as lying on an edge
# (not a vertex). Missing a vertex whose interior angle is within _VERTEX_TOL of pi changes the
# margin by at most _VERTEX_TOL x the polygon's diameter (< 1e-9 m for these robots).
_VERTEX_TOL = 1e-9


def cog_f(build: Build, w: np.ndarray, f: Frame) -> np.ndarray:
    """Centre of gravity from a Frame (see `cog`). (..., 2)"""
    return f._block(3 * build.n, 1)[..., 0, :]


def cog(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Mass-weighted centre of gravity: (...,3), (...,n) -> (..., 2).

    Head mass at the middle of the head half-link (p_h + l/2 e(theta_h)); segment i's mass at
    axis_i - cog_offset e(theta_i) (+ offset = toward the head).
    """
    w = np.asarray(w, dtype=float)
    return cog_f(build, w, frame(build, w, phi))


def hull_margin(points: np.ndarray, valid: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Signed distance of p inside the convex hull of the valid points.

    points (..., K, 2), valid (..., K) bool, p (..., 2) -> (...,).
    Positive: p is inside, at that distance from the boundary (exactly: the minimum over the hull
    edges of the distance to the edge's line). Negative: p is outside (the most negative signed
    distance to a hull edge's line); <= 0 on the boundary or when the valid points are collinear;
    -inf with fewer than two distinct valid points.

    O(K^2) per hull, no loop (`_hull_margin_c`, on complex points). Coordinates are taken from the
    centroid c of the valid points (inside the hull); invalid points are moved onto c, where they are
    harmless. Seen from a point a, the other points lie at angles measured from the direction a -> c;
    a is a hull vertex iff they span less than pi, and then its most clockwise point is its successor
    on the counter-clockwise hull: the hull edges are exactly the pairs (vertex, successor). With
    q_a = a - c the angles come from W = conj(q_a) q_b (one K x K complex product): atan2 of
    (c - a) x (b - a) = -Im W over (c - a) . (b - a) = |q_a|^2 - Re W. (The straightforward
    formulation — the support function along the normal of each of the K(K-1)/2 pairs, O(K^3) — is
    the reference in tests/unit/amrd/test_perf_core.py; they agree to 1e-15 inside.)
    Two valid points that coincide exactly are not supported (contacts of distinct wheels).
    """
    points = np.ascontiguousarray(points, dtype=float)
    vf = np.asarray(valid, dtype=bool) * 1.0
    p = np.asarray(p, dtype=float)
    pts = points.view(np.complex128)[..., 0]
    return _hull_margin_c(pts, vf, vf.sum(-1), (p[..., 0] + 1j * p[..., 1])[..., None] - pts)


def _hull_margin_c(pts: np.ndarray, vf: np.ndarray, cnt: np.ndarray, pmc: np.ndarray) -> np.ndarray:
    """`hull_margin` on complex points pts (..., K), validity vf (..., K) 1.0/0.0 and its count (...,),
    pmc = p - pts (..., K) complex; pts and pmc may be one pose for a batch of vf (several modes).

    A point is a vertex iff sin(span) > tol, span = the max - min of the angles at which it sees the
    others (from the point to its most counter-clockwise and most clockwise points). An invalid point
    a has q_a = +-0, so it sees every point at an angle in {0, +-pi} and its span is 0, pi or 2 pi:
    never a vertex, without a mask.
    """
    K = pts.shape[-1]
    c = (vf[..., None, :] @ pts[..., :, None])[..., 0] / np.maximum(cnt, 1.0)[..., None]  # (..., 1) centroid of the valid points
    q = (pts - c) * vf  # (..., K) from c; invalid points at c (q = +-0)
    cq = np.conj(q)
    W = cq[..., :, None] * q[..., None, :]  # conj(q_a) q_b
    bshape = W.shape[:-2]
    X = W.reshape(bshape + (K * K,))[..., :: K + 1].real[..., :, None] - W.real  # |q_a|^2 - q_a . q_b = (c - a) . (b - a)
    # Im W = q_a x q_b = -(c - a) x (b - a): ang is minus the CCW angle from a -> c (atan2 is odd in y),
    # so a's successor (the most clockwise point) is its argmax.
    ang = np.arctan2(W.imag, X)
    af = ang.reshape(bshape + (K * K,))
    af[..., :: K + 1] = 0.0  # a itself: neutral (angle 0 is never extreme at a vertex)
    row0, rowK, shift = _flat_points(bshape, K)
    lo = ang.argmax(-1)
    hi = ang.argmin(-1)
    hi += rowK  # flat index of (a, hi(a)) in ang
    lo += rowK  # flat index of (a, lo(a)) in ang
    af = af.reshape(-1)
    span = af[lo] - af[hi]  # max - min of the CCW angles seen from a
    lo -= shift  # flat index in q of lo(a), a's successor if a is a vertex
    ce = cq.reshape(-1)[lo] - cq  # conj of the edge a -> successor (most clockwise point seen from a)
    dist = (ce * pmc).imag / np.maximum(np.abs(ce), 1e-300)  # e x (p - a) / |e|
    vertex = np.sin(span) > _VERTEX_TOL
    m = np.minimum.reduce(np.where(vertex, dist, np.inf), axis=-1)  # + when p is left of every CCW edge (inside)
    return np.where(m < np.inf, m, -np.inf)


_FLAT: dict = {}


def _flat_points(bshape: tuple, K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For (*bshape, K) points (cached): the flat index of the first point of each point's set, the flat
    index of each point's row in the (*bshape, K, K) angle array, and their difference."""
    key = (bshape, K)
    r = _FLAT.get(key)
    if r is None:
        if len(_FLAT) > 64:
            _FLAT.clear()
        pt = np.arange(int(np.prod(bshape, dtype=int)) * K).reshape(bshape + (K,))
        row0 = pt - pt % K
        r = _FLAT[key] = (row0, pt * K, pt * K - row0)
    return r


def stability_margin_f(build: Build, w: np.ndarray, f: Frame, grounded: np.ndarray) -> np.ndarray:
    """Stability margin from a Frame; grounded (..., n) bool (the axis rows of T_sigma).
    One pose may be checked in several modes by broadcasting (f of one pose, grounded (N, n))."""
    k = consts(build)
    n = build.n
    Lc = f.Lc
    vx = np.asarray(grounded) @ k.Rv  # (..., 2n + 1): valid contacts and their count
    return _hull_margin_c(Lc[..., n: 3 * n], vx[..., : 2 * n], vx[..., 2 * n], Lc[..., k.o_pc: k.o_pc + 2 * n])


def stability_margin(build: Build, w: np.ndarray, phi: np.ndarray, lifted: np.ndarray) -> np.ndarray:
    """CoG margin inside the support polygon of the grounded axes' contacts.

    w (...,3), phi (...,n), lifted (..., n) bool -> (...,) [m].
    """
    lifted = np.asarray(lifted, dtype=bool)
    w, phi = np.asarray(w, dtype=float), np.asarray(phi, dtype=float)
    return stability_margin_f(build, w, frame(build, w, phi), ~lifted)


def is_stable(build: Build, w, phi, lifted) -> np.ndarray:
    """Statically stable with the build's margin (stability.margin_m). (...,) bool"""
    return stability_margin(build, w, phi, lifted) > build.stability.margin_m
