"""Static stability: the centre of gravity inside the support polygon of the grounded contacts (DESIGN.md §2).

margin > 0: the CoG is inside the convex hull of the grounded wheel contacts, by that distance [m].
margin <= 0: outside (or on the boundary, or fewer than two non-collinear contacts).
"""
from __future__ import annotations

import numpy as np

from ..config import Build
from .kinematics import Frame, contact_points_f, frame

# A point whose neighbours span an angle closer to pi than this is treated as lying on an edge
# (not a vertex). Missing a vertex whose interior angle is within _VERTEX_TOL of pi changes the
# margin by at most _VERTEX_TOL x the polygon's diameter (< 1e-9 m for these robots).
_VERTEX_TOL = 1e-9


def cog_f(build: Build, w: np.ndarray, f: Frame) -> np.ndarray:
    """Centre of gravity from a Frame (see `cog`). (..., 2)"""
    m = build.seg_mass
    total = build.head_mass + m.sum()
    seg = m @ f.axes  # sum_i m_i axis_i
    if build.cog_offset:
        seg = seg - build.cog_offset * (m @ f.E[..., 1:, :])
    head = w[..., :2] + (0.5 * build.l) * f.E[..., 0, :]
    return (build.head_mass * head + seg) * (1.0 / total)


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

    O(K^2) per hull, no loop. Coordinates are taken from the centroid c of the valid points (inside
    the hull); invalid points are moved onto c, where they are harmless. Seen from a point a, the
    other points lie at angles measured from the direction a -> c; a is a hull vertex iff they span
    less than pi (the sine of the span from the most clockwise to the most counter-clockwise point
    is positive), and then its most clockwise point is its successor on the counter-clockwise hull:
    the hull edges are exactly the pairs (vertex, successor). With q_a = a - c the angles are
    atan2(q_a x-perp q_b, |q_a|^2 - q_a . q_b): two K x K Gram products. (The straightforward
    formulation — the support function along the normal of each of the K(K-1)/2 pairs, O(K^3) —
    is the reference in tests/test_perf_core.py; they agree to 1e-15 inside.) Two valid points
    that coincide exactly are not supported (contacts of distinct wheels).
    """
    points = np.asarray(points, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    p = np.asarray(p, dtype=float)
    K = points.shape[-2]
    bshape = points.shape[:-2]
    vf = valid * 1.0
    c = (points * vf[..., None]).sum(-2) / np.maximum(vf.sum(-1), 1.0)[..., None]  # centroid of the valid points
    q = (points - c[..., None, :]) * vf[..., None]  # (..., K, 2) from c; invalid points at c (q = 0)
    qp = q[..., ::-1] * _NPERP  # (y, -x): qp_a . q_b = -(q_a x q_b)
    qT = q.swapaxes(-1, -2)
    G = q @ qT  # q_a . q_b
    X = np.diagonal(G, axis1=-2, axis2=-1)[..., :, None] - G  # (c - a) . (b - a)
    Y = qp @ qT  # (c - a) x (b - a) = -(q_a x q_b)
    ang = np.arctan2(Y, X)  # (..., K, K), CCW-positive from a -> c
    ang.reshape(bshape + (K * K,))[..., :: K + 1] = 0.0  # a itself: neutral (angle 0 is never extreme at a vertex)
    pt, row0 = _flat_points(bshape, K)  # flat index of each point a, and of point 0 of a's hull
    qx, qy = q[..., 0].reshape(-1), q[..., 1].reshape(-1)
    b_lo = ang.argmin(-1) + row0  # most clockwise point seen from a: a's successor if a is a vertex
    b_hi = ang.argmax(-1) + row0  # most counter-clockwise
    ax, ay = qx[pt], qy[pt]
    ex, ey = qx[b_lo] - ax, qy[b_lo] - ay  # edge a -> successor
    fx, fy = qx[b_hi] - ax, qy[b_hi] - ay
    ee = np.hypot(ex, ey)
    span_sin = (ex * fy - ey * fx) / np.maximum(ee * np.hypot(fx, fy), 1e-300)
    vertex = (span_sin > _VERTEX_TOL) & valid
    pc = p - c
    dist = (ex * (pc[..., None, 1] - ay) - ey * (pc[..., None, 0] - ax)) / np.maximum(ee, 1e-300)
    m = np.where(vertex, dist, np.inf).min(-1)  # + when p is left of every CCW edge (inside)
    return np.where(m < np.inf, m, -np.inf)


_NPERP = np.array([1.0, -1.0])
_FLAT: dict = {}


def _flat_points(bshape: tuple, K: int) -> tuple[np.ndarray, np.ndarray]:
    """For (*bshape, K) points: the flat index of every point and of the first point of its set (cached)."""
    key = (bshape, K)
    r = _FLAT.get(key)
    if r is None:
        if len(_FLAT) > 64:
            _FLAT.clear()
        pt = np.arange(int(np.prod(bshape, dtype=int)) * K).reshape(bshape + (K,))
        r = _FLAT[key] = (pt, pt - pt % K)
    return r


def stability_margin_f(build: Build, w: np.ndarray, f: Frame, grounded: np.ndarray) -> np.ndarray:
    """Stability margin from a Frame; grounded (..., n) bool (the axis rows of T_sigma)."""
    pts = contact_points_f(build, f)  # (..., 2n, 2)
    valid = np.repeat(grounded, 2, axis=-1)
    p = cog_f(build, w, f)
    shape = pts.shape[:-2] if pts.shape[:-2] == valid.shape[:-1] else np.broadcast_shapes(pts.shape[:-2], valid.shape[:-1])
    if pts.shape[:-2] != shape:  # one pose, several modes
        pts = np.broadcast_to(pts, shape + pts.shape[-2:])
        p = np.broadcast_to(p, shape + (2,))
    if valid.shape[:-1] != shape:
        valid = np.broadcast_to(valid, shape + valid.shape[-1:])
    return hull_margin(pts, valid, p)


def stability_margin(build: Build, w: np.ndarray, phi: np.ndarray, lifted: np.ndarray) -> np.ndarray:
    """CoG margin inside the support polygon of the grounded axes' contacts.

    w (...,3), phi (...,n), lifted (..., n) bool -> (...,) [m].
    """
    lifted = np.asarray(lifted, dtype=bool)
    w, phi = np.asarray(w, dtype=float), np.asarray(phi, dtype=float)
    return stability_margin_f(build, w, frame(build, w, phi), ~lifted)


def is_stable(build: Build, w, phi, lifted) -> np.ndarray:
    """Statically stable with the build's margin (stability.margin_m). (...,) bool"""
    return stability_margin(build, w, phi, lifted) > build.section("stability")["margin_m"]
