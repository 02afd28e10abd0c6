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

    O(K^2) per hull, no loop: for every point a, the other valid points are seen from a at angles
    measured from the direction to their centroid c (c is inside the hull). a is a hull vertex iff
    those angles span less than pi; then the most clockwise point is a's successor on the
    counter-clockwise hull, and the hull edges are exactly the pairs (vertex, successor).
    (The straightforward formulation — the support function along the normal of every one of the
    K(K-1)/2 pairs, O(K^3) — is the reference in tests/test_perf_core.py.)
    """
    points = np.asarray(points, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    p = np.asarray(p, dtype=float)
    K = points.shape[-2]
    bshape = points.shape[:-2]
    px, py = points[..., 0], points[..., 1]
    vf = valid * 1.0
    inv_cnt = 1.0 / np.maximum(vf.sum(-1), 1.0)
    cx = (px * vf).sum(-1) * inv_cnt  # centroid of the valid points (inside the hull)
    cy = (py * vf).sum(-1) * inv_cnt
    Dx = px[..., None, :] - px[..., :, None]  # D[a, b] = q_b - q_a
    Dy = py[..., None, :] - py[..., :, None]
    rx = (cx[..., None] - px)[..., :, None]  # from a toward the centroid
    ry = (cy[..., None] - py)[..., :, None]
    ang = np.arctan2(rx * Dy - ry * Dx, rx * Dx + ry * Dy)  # (..., K, K), CCW-positive from r
    ok_b = (np.abs(Dx) + np.abs(Dy) > 1e-12) & valid[..., None, :]
    lo = np.where(ok_b, ang, np.inf)
    flat = lo.argmin(-1) + _flat_rows(bshape, K)  # (..., K): flat index of (a, successor of a)
    amin = lo.reshape(-1)[flat]
    amax = np.where(ok_b, ang, -np.inf).max(-1)
    vertex = (amax - amin < np.pi - _VERTEX_TOL) & valid  # False when a sees no other point (amin = inf)
    ex = Dx.reshape(-1)[flat]  # edge a -> successor
    ey = Dy.reshape(-1)[flat]
    dist = (ex * (p[..., None, 1] - py) - ey * (p[..., None, 0] - px)) / np.maximum(np.hypot(ex, ey), 1e-300)
    m = np.where(vertex, dist, np.inf).min(-1)  # + when p is left of every CCW edge (inside)
    return np.where(m < np.inf, m, -np.inf)


_FLAT: dict = {}


def _flat_rows(bshape: tuple, K: int) -> np.ndarray:
    """Flat offsets of the rows of a (*bshape, K, K) array, shaped (*bshape, K) (cached)."""
    key = (bshape, K)
    r = _FLAT.get(key)
    if r is None:
        if len(_FLAT) > 64:
            _FLAT.clear()
        r = _FLAT[key] = (np.arange(int(np.prod(bshape, dtype=int)) * K) * K).reshape(bshape + (K,))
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
