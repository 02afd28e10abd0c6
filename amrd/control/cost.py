"""Sub-task cost V(q) = sum_i 1/d_i (eq 29) over the segments and every obstacle, and eta = dV/d[phi, rho] (eq 20).

d_ik is the distance of segment i to obstacle k's edge (its centre distance less its radius), measured
from one of two points (the build's control.obstacle_distance, docs/design.md §Inputs):
  axis  p_i, the wheel-axis point (the paper's eq 29);
  body  c_ik = p_i + t* l e(theta_i), the point of segment i's centre line (length 2l, centred on p_i)
        closest to o_k, t* in [-1, 1].
"""
from __future__ import annotations

import numpy as np

from amrd.build.config import Build
from amrd.model.kinematics import Frame, consts, frame

D_FLOOR = 1e-3  # [m] distances are floored here so that V and eta stay finite at contact


def _mg_tiled(k, n_obs: int) -> np.ndarray:
    """consts.Mg stacked for n_obs obstacles (cached in the build's constants)."""
    M = k.cache.get(("Mg", n_obs))
    if M is None:
        if len(k.cache) > 64:
            k.cache.clear()
        M = k.cache[("Mg", n_obs)] = np.tile(k.Mg, (n_obs, 1))
    return M


def _is_body(build: Build, distance: str | None) -> bool:
    distance = distance or build.control.obstacle_distance
    if distance not in ("axis", "body"):
        raise ValueError(f"obstacle distance {distance!r}: expected 'axis' or 'body'")
    return distance == "body"


def _split(obstacles: np.ndarray):
    """Centres as complex (..., k) and radii (..., k) or None."""
    radius = obstacles[..., 2] if obstacles.shape[-1] > 2 else None
    if radius is not None:
        obstacles = obstacles[..., :2]
    o = obstacles.view(np.complex128)[..., 0] if obstacles.flags.c_contiguous else obstacles[..., 0] + 1j * obstacles[..., 1]
    return o, radius


def _closest(build: Build, f: Frame, o: np.ndarray, body: bool):
    """c_ik - o_k (..., k, n) complex and t_ik (None for the axis points): c_ik = p_i + t_ik l zeta_i, the
    point of segment i's centre line closest to o_k, t_ik = clip(Re(conj(zeta_i) (o_k - p_i)) / l, -1, 1)."""
    k = consts(build)
    n = build.n
    diff = f.Lc[..., None, :n] - o[..., :, None]  # (..., k, n) p_i - o_k
    if not body:
        return diff, None
    cE = f.Lc[..., None, k.o_cE: k.o_cE + n]  # conj(zeta_i) of the links
    t = np.clip((cE * diff).real * (-1.0 / build.l), -1.0, 1.0)
    return diff + (t * build.l) * np.conj(cE), t


def obstacle_distances(build: Build, w, phi, obstacles, distance: str | None = None):
    """d_ik (..., k, n) of the cost (floored at D_FLOOR) and t_ik (..., k, n) of the closest point
    c_ik = p_i + t_ik l e(theta_i) (zeros for 'axis'); arguments as `obstacle_terms`."""
    obstacles = np.asarray(obstacles, dtype=float)
    o, radius = _split(obstacles)
    diff, t = _closest(build, frame(build, w, phi), o, _is_body(build, distance))
    d = np.abs(diff)
    if radius is not None:
        d -= radius[..., :, None]
    return np.maximum(d, D_FLOOR), np.zeros(d.shape) if t is None else t


def obstacle_terms_f(build: Build, f: Frame, obstacles: np.ndarray, distance: str | None = None):
    """V, d_min, eta from a Frame (see `obstacle_terms`).

    obstacles (..., k, 2) centres, or (..., k, 3) centres and radii r_k: d_ik = |c_ik - o_k| - r_k, the
    distance of segment i's point c_ik to obstacle k's edge (the paper's point obstacle is r_k = 0), floored
    at D_FLOOR. distance (default the build's control.obstacle_distance): 'axis' c_ik = p_i; 'body'
    c_ik = p_i + t_ik l zeta_i, t_ik = clip(Re(conj(zeta_i) (o_k - p_i)) / l, -1, 1), the closest point of
    segment i's centre line.

    In complex form: g_ik = dV/dx + i dV/dy at c_ik = -(c_ik - o_k) / (|c_ik - o_k| d_ik^2). With the
    envelope theorem (t_ik held fixed: dd/dt = 0 inside [-1, 1], t constant where clamped)
    dc_i/dtheta_s = 2l e_perp(theta_s) for s < i and (1 + t_ik) l e_perp(theta_i) for s = i, so
    dV/dtheta_s = l Im(conj(zeta_s) h_s) with h_s = 2 sum_{i>=s} g_i - g_s + sum_k t_sk g_sk
    (g_i = sum_k g_ik; t = 0 for 'axis'). The sums over the obstacles and over i >= s are one matrix
    product with a constant matrix, and eta_j = l sum_{s>=j} dV/dtheta_s another.
    """
    k = consts(build)
    n = build.n
    body = _is_body(build, distance)
    obstacles = np.asarray(obstacles, dtype=float)
    n_obs = obstacles.shape[-2]
    Lc = f.Lc
    if n_obs == 0:
        shape = np.broadcast_shapes(Lc.shape[:-1], obstacles.shape[:-2])
        return np.zeros(shape), np.full(shape, np.inf), np.zeros(shape + (build.m,))
    o, radius = _split(obstacles)
    diff, t = _closest(build, f, o, body)  # c_ik - o_k
    dc = np.abs(diff)
    np.maximum(dc, D_FLOOR, out=dc)
    if radius is None:
        d = dc
        X = diff / d**3
    else:
        d = np.maximum(dc - radius[..., :, None], D_FLOOR)
        X = diff / (dc * d * d)
    inv = 1.0 / d
    flat = d.shape[:-2] + (n_obs * n,)
    V = np.add.reduce(inv.reshape(flat), axis=-1)
    d_min = np.minimum.reduce(d.reshape(flat), axis=-1)
    h = X.reshape(flat) @ _mg_tiled(k, n_obs)  # h_s = 2 sum_{i>=s} g_i - g_s, summed over the obstacles
    if t is not None:
        h = h - np.add.reduce(t * X, axis=-2)  # + sum_k t_sk g_sk (g = -X)
    eta = (Lc[..., k.o_cE: k.o_cE + n] * h).imag @ k.Meta
    return V, d_min, eta


def obstacle_terms(build: Build, w: np.ndarray, phi: np.ndarray, obstacles: np.ndarray, distance: str | None = None):
    """V, d_min and eta in one pass.

    w (...,3), phi (...,n), obstacles (..., k, 2) or with radii (..., k, 3) (k may be 0); distance 'axis'
    or 'body' (None: the build's control.obstacle_distance)
      -> V (...,), d_min (...,) [m, inf when k = 0], eta (..., n+n_w).
    eta_j = dV/dphi_j = sum_{s>=j} dV/dtheta_s, with dc_i/dtheta_s = 2l e_perp(theta_s) for s<i and
    (1 + t_i) l e_perp(theta_i) for s=i (t = 0 on the axis point; docs/design.md §Inputs); dV/drho = 0.
    """
    return obstacle_terms_f(build, frame(build, w, phi), obstacles, distance)


def cost_V(build: Build, w, phi, obstacles, distance: str | None = None) -> np.ndarray:
    """V(q) = sum 1/d_i, eq (29). (...,)"""
    return obstacle_terms(build, w, phi, obstacles, distance)[0]
