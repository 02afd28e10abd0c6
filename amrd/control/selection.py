"""Mode selection (27)-(28): predict the closed loop (21)+(23) over [t_k, t_k + dT] for every admissible
candidate at once (batched over the candidate axis), then pick the lowest
J = varphi(q_hat(t_{k+1})) + integral of Gamma, under the static-stability and practicality constraints.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..config import Build
from ..model.modes import ModeTable, practical
from ..model.stability import stability_margin
from .step import control_step


@dataclass
class Prediction:
    """Everything the selector needs at t_k. obstacles / obstacle_vel (k, 2); trajectory: t -> (w_d, wd_dot)."""

    t_k: float
    w: np.ndarray
    phi: np.ndarray
    trajectory: object
    obstacles: np.ndarray
    obstacle_vel: np.ndarray


@dataclass
class Selection:
    """Result of one selection. index into the table; J (N,) with inf for rejected candidates;
    `rejected` counts per reason; `fallback` is True when nothing was admissible (all grounded chosen)."""

    index: int
    lifted: np.ndarray
    J: np.ndarray
    fallback: bool
    reason: str
    rejected: dict = field(default_factory=dict)
    elapsed_ms: float = 0.0
    n_candidates: int = 0


def predict_costs(build: Build, table: ModeTable, cand: np.ndarray, pred: Prediction, controller: str,
                  dt: float | None = None):
    """Integrate the closed loop for the candidate modes `cand` (indices, (C,)).

    Returns J (C,), stable (C,) bool, full_rank (C,) bool, in_limits (C,) bool.
    Explicit Euler at the prediction step, with kappa(t) and the obstacle's constant-velocity motion.
    """
    sel = build.section("selection")
    dt = dt or sel["prediction_dt"]
    steps = max(1, int(round(build.dT / dt)))
    h = build.dT / steps
    C = cand.shape[0]
    rows = table.rows[cand]
    lifted = table.lifted[cand]
    w = np.broadcast_to(pred.w, (C, 3)).copy()
    phi = np.broadcast_to(pred.phi, (C, build.n)).copy()
    J = np.zeros(C)
    stable = np.ones(C, dtype=bool)
    full_rank = np.ones(C, dtype=bool)
    in_limits = np.ones(C, dtype=bool)
    check_stab = build.section("stability")["enabled"]
    margin = build.section("stability")["margin_m"]
    use_gamma = sel["gamma"] == "V"
    for i in range(steps):
        t = pred.t_k + i * h
        w_d, wd_dot = pred.trajectory(t)
        obs = pred.obstacles + pred.obstacle_vel * (t - pred.t_k)
        r = control_step(build, controller, t, pred.t_k, w, phi, rows, w_d, wd_dot, obs)
        if use_gamma:
            J += r.V * h  # integral of Gamma = V, rectangle rule
        full_rank &= r.s > sel["rank_tol"]
        w = w + h * r.w_dot
        phi = phi + h * r.u[:, : build.n]
        in_limits &= np.abs(phi).max(axis=1) <= build.joint_angle_max
        if check_stab:
            stable &= stability_margin(build, w, phi, lifted) > margin
    if sel["phi"] == "V":
        t_end = pred.t_k + build.dT
        obs = pred.obstacles + pred.obstacle_vel * build.dT
        w_d, wd_dot = pred.trajectory(t_end)
        J += control_step(build, controller, t_end, pred.t_k, w, phi, rows, w_d, wd_dot, obs).V
    return J, stable, full_rank, in_limits


def select_mode(build: Build, table: ModeTable, pred: Prediction, current: np.ndarray | None = None,
                controller: str | None = None, dt: float | None = None) -> Selection:
    """Eq (27): the admissible candidate of `table` with the lowest J. Mode 0 (all grounded) is the fallback."""
    t0 = time.perf_counter()
    controller = controller or build.controller
    N = len(table)
    J = np.full(N, np.inf)
    ok = practical(build, table.lifted, current)
    rejected = {"practicality": int((~ok).sum())}
    cand = np.flatnonzero(ok)
    if cand.size:
        Jc, stable, full_rank, in_limits = predict_costs(build, table, cand, pred, controller, dt)
        good = stable & full_rank & in_limits & np.isfinite(Jc)
        rejected.update(stability=int((~stable).sum()), singular=int((~full_rank).sum()),
                        joint_limit=int((~in_limits).sum()))
        J[cand[good]] = Jc[good]
    if np.isfinite(J).any():
        idx = int(np.argmin(J))
        fallback, reason = False, "ok"
    else:
        idx = 0
        fallback = True
        reason = "no admissible candidate: " + ", ".join(f"{k}={v}" for k, v in rejected.items() if v) + "; all grounded"
    return Selection(index=idx, lifted=table.lifted[idx].copy(), J=J, fallback=fallback, reason=reason,
                     rejected=rejected, elapsed_ms=(time.perf_counter() - t0) * 1e3, n_candidates=int(cand.size))
