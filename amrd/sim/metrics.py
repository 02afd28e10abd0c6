"""The metrics of a run, one definition for `amrd sim` and the HIL (docs/metrics.md): pure numpy, batched
over the T ticks of a run.

    c = clearance(build, w, phi, obstacles, radii)          # (T,) footprint to obstacle discs [m]
    d = axis_distance(build, w, phi, obstacles, radii)      # (T,) eq (29)'s distance: axis points to discs
    m = run_metrics(build, t, w, phi, u, mode, obstacles, radii, valid, c=c)   # the figures of one run
    g = avoidance_gain(t, c, t_base, c_base, t_from)        # over the grounded baseline, matched ticks
    r = jump_ratio(smooth_metrics, previous_metrics)        # previous / smooth, at the switching ticks

Shapes: w (T, 3), phi (T, n), u (T, m) = [phi_dot, rho_dot], mode (T,) int, obstacles (T, k, 2) with NaN
rows for an obstacle absent at a tick, radii (k,) (None: points), valid (T,) bool (the ticks that count:
the HIL's RUNNING ticks; None: all).

The footprint (seen from above): every link, and the head, is its centre segment widened by the half-tread
tread / 2 (a capsule); every wheel (both tread contacts of every axis and every active wheel) is its
diameter, a segment of length 2 r_w along the link at the contact point. The clearance is the least
distance from an obstacle's disc (centre, radius) to that footprint: < 0 is a collision, a point
obstacle (radius 0) included.
"""
from __future__ import annotations

import numpy as np

from amrd.build.config import Build
from amrd.model.kinematics import axis_points, contact_points, e, joint_points, thetas, wheel_points

TAU_EPS = 1e-9  # [s] tolerance of the time windows against the tick times (float rounding)


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points p (T, k, 1, 2) to segments a-b (T, 1, S, 2) -> (T, k, S)."""
    ab = b - a
    tt = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
    return np.linalg.norm(a + tt[..., None] * ab - p, axis=-1)


def _obstacles(obstacles, T: int, radii) -> tuple[np.ndarray, np.ndarray]:
    ob = np.asarray(obstacles, dtype=float)
    if ob.ndim != 3:
        ob = ob.reshape(T, -1, 2) if ob.size else np.zeros((T, 0 if radii is None else np.size(radii), 2))
    k = ob.shape[1]
    r = np.zeros(k) if radii is None else np.asarray(radii, dtype=float).reshape(-1)
    if r.shape != (k,):
        raise ValueError(f"obstacle radii: got {r.shape[0]} radii for {k} obstacles")
    return ob, r


def footprint(build: Build, w: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The footprint's segments: (a (T, S, 2), b (T, S, 2), half widths (S,)). S = n + 1 links (head
    first, half width tread / 2) + 2 n tread contacts + n_w active wheels (their diameters, width 0)."""
    jp = joint_points(build, w, phi)  # (T, n+1, 2)
    la, lb = np.concatenate((w[:, None, :2], jp[:, :-1]), axis=1), jp
    th = thetas(w, phi)  # (T, n)
    half_d = build.r_w * e(th)  # (T, n, 2) half the wheel's diameter along the link
    cp = contact_points(build, w, phi)  # (T, n, 2, 2)
    wa = [cp[:, :, 0] - half_d, cp[:, :, 1] - half_d]
    wb = [cp[:, :, 0] + half_d, cp[:, :, 1] + half_d]
    if build.n_w:
        wp = wheel_points(build, w, phi)  # (T, n_w, 2)
        hd = half_d[:, build.wheel_axis]
        wa.append(wp - hd)
        wb.append(wp + hd)
    a = np.concatenate([la] + wa, axis=1)
    b = np.concatenate([lb] + wb, axis=1)
    half = np.concatenate((np.full(build.n + 1, 0.5 * build.tread), np.zeros(a.shape[1] - build.n - 1)))
    return a, b, half


def _states_and_obstacles(build: Build, w, phi, obstacles, radii):
    """w (T, 3), phi (T, n) as float arrays and the obstacles (T, k, 2) with their radii (k,)."""
    w = np.asarray(w, dtype=float).reshape(-1, 3)
    phi = np.asarray(phi, dtype=float).reshape(w.shape[0], build.n)
    ob, r = _obstacles(obstacles, w.shape[0], radii)
    return w, phi, ob, r


def clearance(build: Build, w, phi, obstacles, radii=None) -> np.ndarray:
    """(T,) min over obstacles and footprint segments of |o - segment| - half width - radius [m]; inf at a
    tick without obstacles. < 0: the obstacle's disc overlaps the footprint (a collision)."""
    w, phi, ob, r = _states_and_obstacles(build, w, phi, obstacles, radii)
    if not ob.shape[1] or not len(w):
        return np.full(len(w), np.inf)
    a, b, half = footprint(build, w, phi)
    d = _seg_dist(ob[:, :, None, :], a[:, None], b[:, None]) - half - r[None, :, None]  # (T, k, S)
    d = np.where(np.isnan(d), np.inf, d)
    return d.min(axis=(1, 2))


def axis_distance(build: Build, w, phi, obstacles, radii=None) -> np.ndarray:
    """(T,) min over obstacles j and wheel axes i of |p_i - o_j| - r_j [m]: the distance of eq (29) (axis
    points to the obstacle's edge) from the state given; inf at a tick without obstacles."""
    w, phi, ob, r = _states_and_obstacles(build, w, phi, obstacles, radii)
    if not ob.shape[1] or not len(w):
        return np.full(len(w), np.inf)
    ax = axis_points(build, w, phi)  # (T, n, 2)
    d = np.linalg.norm(ax[:, None] - ob[:, :, None], axis=-1) - r[None, :, None]
    return np.where(np.isnan(d), np.inf, d).min(axis=(1, 2))


def switch_ticks(mode) -> np.ndarray:
    """Indices i >= 1 of the ticks whose mode differs from the tick before (the switching ticks)."""
    mode = np.asarray(mode)
    return np.flatnonzero(mode[1:] != mode[:-1]) + 1 if mode.shape[0] > 1 else np.zeros(0, dtype=int)


def jumps_at(u: np.ndarray, idx: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(len(idx), m): per switching tick i, the largest |u_{j+1} - u_j| of the changes into ticks i - 1, i and
    i + 1 (j = i - 2, i - 1, i: the switch's jump, allowed one tick of offset between the recorded mode and
    the input either way) that join valid ticks."""
    T, m = u.shape
    du = np.abs(np.diff(u, axis=0))  # (T-1, m): du[j] = |u_{j+1} - u_j|
    ok = valid[1:] & valid[:-1]
    out = np.zeros((idx.shape[0], m))
    for j in (idx - 2, idx - 1, idx):
        inside = (j >= 0) & (j < T - 1)
        jj = j[inside]
        out[inside] = np.maximum(out[inside], np.where(ok[jj, None], du[jj], 0.0))
    return out


def _fig(a: np.ndarray, f) -> float | None:
    a = a[np.isfinite(a)]
    return float(f(a)) if a.size else None


def run_metrics(build: Build, t, w, phi, u, mode, obstacles, radii=None, valid=None,
                t_from: float | None = None, c=None) -> dict:
    """The figures of one run (docs/metrics.md); t_from: the start of the avoidance window (default
    t_2 = 2 dT, the first switching time a selection made during the run can have shaped the approach
    to: the interval [t_0, t_1) runs all grounded, the mode of [t_1, t_2) came from the state before t_1).
    c: the run's `clearance` series (T,) if already computed."""
    t = np.asarray(t, dtype=float).reshape(-1)
    T = t.shape[0]
    n = build.n
    w = np.asarray(w, dtype=float).reshape(T, 3)
    phi = np.asarray(phi, dtype=float).reshape(T, n)
    u = np.asarray(u, dtype=float).reshape(T, build.m)
    valid = np.ones(T, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    t_from = 2.0 * build.dT if t_from is None else t_from
    c = clearance(build, w, phi, obstacles, radii) if c is None else np.asarray(c, dtype=float)
    d = axis_distance(build, w, phi, obstacles, radii)
    coll = c < 0
    idx = switch_ticks(mode)
    idx = idx[valid[idx]] if idx.size else idx
    jm = jumps_at(u, idx, valid) if idx.size else np.zeros((0, u.shape[1]))
    du = np.abs(np.diff(u, axis=0))[valid[1:] & valid[:-1]] if T > 1 else np.zeros((0, u.shape[1]))
    late = t >= t_from - TAU_EPS
    has_w = bool(build.n_w)
    return {
        "clearance_min_m": _fig(c, np.min),
        "collisions": int(coll.sum()),
        "collision_episodes": int(np.count_nonzero(coll[1:] & ~coll[:-1]) + (1 if T and coll[0] else 0)),
        "d_min_m": _fig(d, np.min),
        "avoidance_from_s": float(t_from),
        "avoidance_clearance_min_m": _fig(c[late], np.min),
        "switch_ticks": int(idx.size),
        "jump_at_switch_phi_dot": float(jm[:, :n].max()) if jm.size else 0.0,
        "jump_at_switch_rho_dot": float(jm[:, n:].max()) if jm.size and has_w else 0.0,
        "max_jump_phi_dot": float(du[:, :n].max()) if du.size else 0.0,
        "max_jump_rho_dot": float(du[:, n:].max()) if du.size and has_w else 0.0,
    }


def avoidance_gain(t, c, t_base, c_base, t_from: float) -> float | None:
    """min clearance of a run minus the grounded baseline's, both over the ticks t >= t_from that the two
    runs share (matched by time, to 1e-6 s) [m]; None when they share none or one has no obstacle."""
    t, c = np.asarray(t, dtype=float), np.asarray(c, dtype=float)
    tb, cb = np.asarray(t_base, dtype=float), np.asarray(c_base, dtype=float)
    ki, kb = np.round(t * 1e6).astype(np.int64), np.round(tb * 1e6).astype(np.int64)
    common, ia, ib = np.intersect1d(ki, kb, return_indices=True)
    keep = common >= round((t_from - TAU_EPS) * 1e6)
    a, b = c[ia[keep]], cb[ib[keep]]
    if not a.size or not (np.isfinite(a).any() and np.isfinite(b).any()):
        return None
    return float(np.min(a) - np.min(b))


JUMP_KEYS = ("jump_at_switch_phi_dot", "jump_at_switch_rho_dot")
WHOLE_RUN_KEYS = ("max_jump_phi_dot", "max_jump_rho_dot")


def jump_ratio(smooth: dict, previous: dict) -> dict:
    """previous / smooth of the jumps at the switching ticks (the paper's Figs 8/10 measure) and, beside
    them, of the whole-run largest tick-to-tick changes; None where smooth's figure is 0."""
    def ratio(k):
        a, b = previous.get(k), smooth.get(k)
        return float(a) / float(b) if a is not None and b else None
    return {k: ratio(k) for k in JUMP_KEYS + WHOLE_RUN_KEYS}


__all__ = ["TAU_EPS", "footprint", "clearance", "axis_distance", "switch_ticks", "jumps_at", "run_metrics",
           "avoidance_gain", "jump_ratio", "JUMP_KEYS", "WHOLE_RUN_KEYS"]
