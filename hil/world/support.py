"""The robot's support, derived here from the build's parameters alone: where its masses and wheel contacts
are, how its weight divides among the grounded contacts, and whether it stands.

Geometry (0-based; the head half-link from p_h to joint_1, link i of length 2 l with its wheel axis in the
middle): theta_h = w_3, theta_i = theta_h + phi_1 + ... + phi_i; joint_1 = p_h + l e(theta_h),
axis_i = joint_i + l e(theta_i), joint_{i+1} = axis_i + l e(theta_i). Masses: the head's at p_h + l/2 e(theta_h),
segment i's at axis_i - cog_offset e(theta_i). Contacts: per axis its wheels at axis_i + y e_perp(theta_i).

Loads: the chain, rigid at its current shape, stands on linear contact springs of stiffness k_c (the
ground's and tyre's compliance; k_c = k grip_c while an axis lifts or lowers). A contact's compression is
d_c = z + a x_c + b y_c (x, y from the centre of mass G); its force f_c = k_c d_c. Static equilibrium,
three equations: sum f_c = m g, sum f_c x_c = 0, sum f_c y_c = 0, i.e. (A^T K A) q = (m g, 0, 0) with the
rows A_c = (1, x_c, y_c). A contact cannot pull (unilateral): the most tensile one is released and the
system solved again, a released one that would be compressed is put back, until every force is >= 0.
The robot stands iff G is inside the convex hull of the contacts with k_c > 0 (then such loads exist);
its margin is G's signed distance to that hull.
"""
from __future__ import annotations

import math

import numpy as np

G = 9.81


def chain_poses(l: float, w, phi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(head origin and angle, axis points (n, 2), link angles (n,)) of the chain w (3,), phi (n,)."""
    w = np.asarray(w, dtype=float)
    th = w[2] + np.cumsum(np.asarray(phi, dtype=float))
    x0, y0, a0 = w.tolist()
    jx, jy = x0 + l * math.cos(a0), y0 + l * math.sin(a0)
    axes = []
    for c, s in zip(np.cos(th).tolist(), np.sin(th).tolist()):  # per link, in Python floats: the same arithmetic
        dx, dy = l * c, l * s
        ax, ay = jx + dx, jy + dy
        axes.append((ax, ay))
        jx, jy = ax + dx, ay + dy
    return w, np.array(axes, dtype=float).reshape(-1, 2), th


def joint_chain(l: float, w, phi) -> np.ndarray:
    """joint_1 .. joint_{n+1} (n+1, 2): the ends of the head and of every link."""
    _, axes, th = chain_poses(l, w, phi)
    e = np.stack((np.cos(th), np.sin(th)), axis=1)
    return np.vstack((axes[:1] - l * e[:1], axes + l * e))


def centre_lines(l: float, w, phi) -> np.ndarray:
    """Centre-line segments (start, end) of the head and of every link, (n+1, 2, 2)."""
    w = np.asarray(w, dtype=float)
    jp = joint_chain(l, w, phi)
    starts = np.vstack((w[None, :2], jp[:-1]))
    return np.stack((starts, jp), axis=1)


def clearance_of(seg: np.ndarray, positions, radii, link_radius: float) -> float:
    """min over obstacles (centres (k, 2), radii (k,)) and segments `seg` (m, 2, 2) of the distance from the
    centre to the centre line less the obstacle's radius and `link_radius` [m]."""
    a, b = seg[:, 0], seg[:, 1]
    ab = b - a
    best = math.inf
    for p, radius in zip(positions, radii):
        tt = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
        d = np.hypot(*(a + tt[:, None] * ab - p).T).min() - radius - link_radius
        best = min(best, float(d))
    return best


def hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (monotone chain), counter-clockwise, of (K, 2) points -> (H, 2); collinear points dropped."""
    return np.array(hull_list(points), dtype=float).reshape(-1, 2)


def hull_list(points: np.ndarray) -> list[tuple[float, float]]:
    """`hull` as a list of (x, y) in Python floats."""
    pts = sorted(set(map(tuple, np.round(points, 12).tolist())))  # Python floats: the same values, cheaper to compare
    if len(pts) < 3:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lo: list = []
    hi: list = []
    for p in pts:
        while len(lo) >= 2 and cross(lo[-2], lo[-1], p) <= 1e-15:
            lo.pop()
        lo.append(p)
    for p in reversed(pts):
        while len(hi) >= 2 and cross(hi[-2], hi[-1], p) <= 1e-15:
            hi.pop()
        hi.append(p)
    return lo[:-1] + hi[:-1]


def support_margin(points: np.ndarray, g) -> float:
    """Signed distance [m] of g inside the convex hull of `points` (K, 2): > 0 inside, < 0 outside; with
    fewer than three non-collinear points the distance to the segment they span, negated (-inf: none)."""
    if len(points) == 0:
        return -math.inf
    hl = hull_list(points)
    if len(hl) >= 3:  # G against every counter-clockwise edge, in Python floats (numpy's arithmetic, elementwise)
        gx, gy = (float(v) for v in g)
        ex = [b[0] - a[0] for a, b in zip(hl, hl[1:] + hl[:1])]
        ey = [b[1] - a[1] for a, b in zip(hl, hl[1:] + hl[:1])]
        nrm = np.hypot(ex, ey).tolist()
        inside = min((exi * (gy - a[1]) - eyi * (gx - a[0])) / ni for exi, eyi, a, ni in zip(ex, ey, hl, nrm))
        if inside >= 0.0:
            return inside
    h = np.array(hl, dtype=float).reshape(-1, 2)
    g = np.asarray(g, dtype=float)
    if len(h) < 3:
        a, b = h[0], h[-1]
        ab = b - a
        t = 0.0 if not ab.any() else float(np.clip(np.dot(g - a, ab) / np.dot(ab, ab), 0.0, 1.0))
        return -float(np.hypot(*(a + t * ab - g)))
    e = np.roll(h, -1, axis=0) - h
    nrm = np.hypot(e[:, 0], e[:, 1])
    inside = (e[:, 0] * (g[1] - h[:, 1]) - e[:, 1] * (g[0] - h[:, 0])) / nrm  # > 0 left of each CCW edge
    if inside.min() >= 0.0:
        return float(inside.min())
    # outside: the distance to the hull's boundary (nearest point on an edge)
    t = np.clip(((g - h) * e).sum(1) / nrm ** 2, 0.0, 1.0)
    return -float(np.hypot(*(h + t[:, None] * e - g).T).min())


def contact_loads(points: np.ndarray, k: np.ndarray, g, weight: float) -> np.ndarray:
    """Unilateral compliant-contact loads [N] (K,) of a rigid body of `weight` [N] with its centre of mass
    at g on contact springs k (K,) >= 0 at `points` (K, 2). Contacts with k = 0 carry nothing. When no
    set of compressed contacts holds the weight (g outside their hull) the least-squares loads of the best
    set are returned (the caller knows from `support_margin` that the robot falls)."""
    K = len(points)
    f = np.zeros(K)
    cand = k > 0.0
    if not cand.any() or weight <= 0.0:
        return f
    A = np.column_stack((np.ones(K), points - np.asarray(g, dtype=float)))
    rhs = np.array([weight, 0.0, 0.0])
    on = cand.copy()
    for _ in range(4 * K):
        Ao = A[on]
        q = np.linalg.lstsq(Ao.T @ (Ao * k[on, None]), rhs, rcond=1e-12)[0]
        d = A @ q  # compression of every contact under this solution
        f = np.where(on, k * d, 0.0)
        if f.min() < -1e-9 * weight:
            on[int(np.argmin(f))] = False  # release the most tensile contact
            if not on.any():
                break
            continue
        back = cand & ~on & (d > 1e-12)
        if back.any():
            on[int(np.argmax(np.where(back, d, -np.inf)))] = True  # a released contact pressed again
            continue
        break
    return np.maximum(f, 0.0)


def lever_loads(l: float, n: int, head_mass: float, seg_mass: np.ndarray, cog_offset: float,
                support: np.ndarray) -> np.ndarray:
    """Per-axis loads [N] (n,) by the lever rule along the straightened chain over the supporting axes (n,)
    bool; masses beyond the end supports go to the end support (the `ideal` preset: a plant that cannot tip)."""
    pos_axes = 2.0 * l * (np.arange(n) + 1.0)  # arc length of axis i from p_h
    masses = [(0.5 * l, head_mass)] + [(pos_axes[i] - cog_offset, float(seg_mass[i])) for i in range(n)]
    sup = np.flatnonzero(support)
    load = np.zeros(n)
    if sup.size:
        ps = pos_axes[sup]
        for x, m in masses:
            j = np.searchsorted(ps, x)
            if j == 0:
                load[sup[0]] += m
            elif j >= sup.size:
                load[sup[-1]] += m
            else:
                a, c = ps[j - 1], ps[j]
                fr = (x - a) / (c - a)
                load[sup[j - 1]] += m * (1.0 - fr)
                load[sup[j]] += m * fr
    return load * G
