"""Static stability: the centre of gravity inside the support polygon of the grounded contacts (DESIGN.md §2).

margin > 0: the CoG is inside the convex hull of the grounded wheel contacts, by that distance [m].
margin <= 0: outside (or on the boundary, or fewer than two non-collinear contacts).
"""
from __future__ import annotations

import numpy as np

from ..config import Build
from .kinematics import axis_points, contact_points, e, thetas

_PAIR_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def cog(build: Build, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Mass-weighted centre of gravity: (...,3), (...,n) -> (..., 2).

    Head mass at the middle of the head half-link (p_h + l/2 e(theta_h)); segment i's mass at
    axis_i - cog_offset e(theta_i) (+ offset = toward the head).
    """
    th = thetas(w, phi)
    ax = axis_points(build, w, phi)
    seg = ax - build.cog_offset * e(th)
    head = w[..., :2] + 0.5 * build.l * e(w[..., 2])
    m = build.seg_mass
    total = build.head_mass + m.sum()
    return (build.head_mass * head + np.einsum("i,...ic->...c", m, seg)) / total


def _pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    if k not in _PAIR_CACHE:
        a, b = np.triu_indices(k, 1)
        _PAIR_CACHE[k] = (a, b)
    return _PAIR_CACHE[k]


def hull_margin(points: np.ndarray, valid: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Signed distance of p inside the convex hull of the valid points.

    points (..., K, 2), valid (..., K) bool, p (..., 2) -> (...,).
    dist(p, boundary) = min over unit directions d of max_q d.(q - p); the minimum is reached at
    an edge normal, and every edge normal is the normal of some pair of points, so minimising over
    the normals of all valid pairs is exact. Negative when p is outside.
    """
    a, b = _pairs(points.shape[-2])
    q = points - p[..., None, :]  # (..., K, 2)
    edge = q[..., b, :] - q[..., a, :]  # (..., P, 2)
    length = np.hypot(edge[..., 0], edge[..., 1])
    ok = valid[..., a] & valid[..., b] & (length > 1e-12)
    nrm = np.stack((-edge[..., 1], edge[..., 0]), axis=-1) / np.where(length > 1e-12, length, 1.0)[..., None]
    proj = np.einsum("...pc,...kc->...pk", nrm, q)  # (..., P, K)
    big = np.inf
    hi = np.where(valid[..., None, :], proj, -big).max(axis=-1)  # support in +n
    lo = np.where(valid[..., None, :], -proj, -big).max(axis=-1)  # support in -n
    h = np.minimum(hi, lo)
    h = np.where(ok, h, big)
    m = h.min(axis=-1)
    return np.where(np.isfinite(m), m, -big)


def stability_margin(build: Build, w: np.ndarray, phi: np.ndarray, lifted: np.ndarray) -> np.ndarray:
    """CoG margin inside the support polygon of the grounded axes' contacts.

    w (...,3), phi (...,n), lifted (..., n) bool -> (...,) [m].
    """
    lifted = np.asarray(lifted, dtype=bool)
    w, phi = np.asarray(w, dtype=float), np.asarray(phi, dtype=float)
    shape = np.broadcast_shapes(w.shape[:-1], phi.shape[:-1], lifted.shape[:-1])
    w = np.broadcast_to(w, shape + (3,))
    phi = np.broadcast_to(phi, shape + (build.n,))
    pts = contact_points(build, w, phi).reshape(shape + (2 * build.n, 2))  # (..., 2n, 2)
    valid = np.repeat(np.broadcast_to(~lifted, shape + (build.n,)), 2, axis=-1)
    return hull_margin(pts, valid, cog(build, w, phi))


def is_stable(build: Build, w, phi, lifted) -> np.ndarray:
    """Statically stable with the build's margin (stability.margin_m). (...,) bool"""
    return stability_margin(build, w, phi, lifted) > build.section("stability")["margin_m"]
