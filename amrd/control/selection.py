"""Mode selection (27)-(28): predict the closed loop (21)+(23) over [t_k, t_k + dT] for every admissible
candidate at once (batched over the candidate axis), then pick the lowest
J = varphi(q_hat(t_{k+1})) + integral of Gamma, under the static-stability and practicality constraints.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..config import Build
from ..model.kinematics import Frame, frame
from ..model.modes import ModeTable, practical
from ..model.stability import stability_margin_f
from .cost import obstacle_terms_f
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
                  dt: float | None = None, integrator: str | None = None):
    """Integrate the closed loop for the candidate modes `cand` (indices, (C,)).

    Returns J (C,), stable (C,) bool, full_rank (C,) bool, in_limits (C,) bool.
    Explicit Euler (selection.integrator 'euler': J by the rectangle rule) or Heun ('heun': second
    order, J by the trapezoid rule; two control_step calls per step) at the prediction step, with
    kappa(t) and the obstacle's constant-velocity motion.
    Stability is checked at every predicted pose after t_k (inside the same `control_step` call that
    computes the next step, from the same kinematics), full rank at every step, joint limits after
    every step. The first step is computed once for all candidates (they share the pose at t_k).
    A candidate is dropped from the batch as soon as it fails a check: its J is then inf and
    only the reasons found up to that step are flagged.
    """
    sel = build.section("selection")
    dt = dt or sel["prediction_dt"]
    steps = max(1, int(round(build.dT / dt)))
    h = build.dT / steps
    n = build.n
    C = cand.shape[0]
    J_out = np.full(C, np.inf)
    stable_out = np.ones(C, dtype=bool)
    rank_out = np.ones(C, dtype=bool)
    limits_out = np.ones(C, dtype=bool)
    alive = np.arange(C)
    rows = table.rows[cand]
    w = np.asarray(pred.w, dtype=float)  # (3,) at t_k, shared by every candidate
    phi = np.asarray(pred.phi, dtype=float)
    J = np.zeros(C)
    check_stab = build.section("stability")["enabled"]
    margin = build.section("stability")["margin_m"]
    use_gamma = sel["gamma"] == "V"
    rank_tol = sel["rank_tol"]
    qmax = build.joint_angle_max
    heun = (integrator or sel["integrator"]) == "heun"
    traj = pred.trajectory
    r2 = None
    for i in range(steps):
        t = pred.t_k + i * h
        with_margin = check_stab and i > 0
        if r2 is not None and not with_margin:
            r = r2  # Heun without a stability check: f(x_i) was computed as the previous corrector
        else:
            w_d, wd_dot = traj(t)
            obs = pred.obstacles + pred.obstacle_vel * (t - pred.t_k)
            r = control_step(build, controller, t, pred.t_k, w, phi, rows, w_d, wd_dot, obs, margin=with_margin)
        ok_rank = r.s > rank_tol
        if heun:
            t1 = t + h
            w_d, wd_dot = traj(t1)
            obs = pred.obstacles + pred.obstacle_vel * (t1 - pred.t_k)
            wp, php = w + h * r.w_dot, phi + h * r.u[..., :n]
            rp = control_step(build, controller, t1, pred.t_k, wp, php, rows, w_d, wd_dot, obs)
            if use_gamma:
                J = J + (0.5 * h) * (r.V + rp.V)  # trapezoid (V at the predictor pose)
            w = w + (0.5 * h) * (r.w_dot + rp.w_dot)
            phi = phi + (0.5 * h) * (r.u[..., :n] + rp.u[..., :n])
            ok_rank = ok_rank & (rp.s > rank_tol)
        else:
            if use_gamma:
                J = J + r.V * h  # integral of Gamma = V, rectangle rule
            w = w + h * r.w_dot
            phi = phi + h * r.u[..., :n]
        ok_lim = np.abs(phi).max(axis=-1) <= qmax
        ok = ok_rank & ok_lim
        if with_margin:
            ok_stab = r.margin > margin  # the pose after step i-1
            ok &= ok_stab
            stable_out[alive[~ok_stab]] = False
        rank_out[alive[~ok_rank]] = False
        limits_out[alive[~ok_lim]] = False
        if not ok.all():
            alive, rows, w, phi, J = alive[ok], rows[ok], w[ok], phi[ok], J[ok]
            if alive.size == 0:
                return J_out, stable_out, rank_out, limits_out
    t_end = pred.t_k + build.dT
    f = None
    if check_stab:
        f = frame(build, w, phi)
        ok_stab = stability_margin_f(build, w, f, rows[:, :n]) > margin
        stable_out[alive[~ok_stab]] = False
        alive, rows, w, phi, J = alive[ok_stab], rows[ok_stab], w[ok_stab], phi[ok_stab], J[ok_stab]
        f = Frame(*(a[ok_stab] for a in f))
    if sel["phi"] == "V" and alive.size:
        obs = pred.obstacles + pred.obstacle_vel * build.dT
        J = J + obstacle_terms_f(build, f if f is not None else frame(build, w, phi), obs)[0]
    J_out[alive] = J
    return J_out, stable_out, rank_out, limits_out


def select_mode(build: Build, table: ModeTable, pred: Prediction, current: np.ndarray | None = None,
                controller: str | None = None, dt: float | None = None, strategy: str | None = None) -> Selection:
    """Eq (27): the admissible candidate of `table` with the lowest J. Mode 0 (all grounded) is the fallback.

    strategy (default: the build's selection.strategy): 'exhaustive' predicts every practical
    candidate; 'beam' (full tables only, else exhaustive) does not enumerate the table, see
    `_beam_candidates`. J (N,) is inf for rejected and for never-evaluated candidates.
    """
    t0 = time.perf_counter()
    controller = controller or build.controller
    sel = build.section("selection")
    strategy = strategy or sel["strategy"]
    N = len(table)
    J = np.full(N, np.inf)
    ok = practical(build, table.lifted, current)
    rejected = {"practicality": int((~ok).sum())}
    if strategy == "beam" and table.kind == "full":
        n_eval, counts = _beam_search(build, table, pred, current, controller, dt, ok, J)
        rejected.update(counts)
    else:
        cand = np.flatnonzero(ok)
        n_eval = int(cand.size)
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
                     rejected=rejected, elapsed_ms=(time.perf_counter() - t0) * 1e3, n_candidates=n_eval)


def _beam_search(build: Build, table: ModeTable, pred: Prediction, current, controller: str, dt, ok: np.ndarray,
                 J: np.ndarray) -> tuple[int, dict]:
    """Beam search over lifted sets, for tables too large to enumerate (n >= 10: 1,000+ modes).

    Seeds: all grounded, every adjacent pair lifted, and the current mode. Each round evaluates (one
    batched `predict_costs`) the not yet evaluated practical neighbours of the beam — one axis lifted
    or grounded, or two adjacent axes flipped (a lifted axis shifted along the body, an adjacent pair
    lifted or grounded) — and keeps the `beam_width` lowest admissible J of everything
    evaluated so far. It stops when a round does not change the beam, or after `beam_rounds`
    (default n) rounds. Lifting more axes can only lower V's reachable set but loses support points
    and rank, so the optimum is usually reached by growing good sets: a local search with memory.
    Fills J (N,) in place (inf = rejected or not evaluated); returns (evaluated count, reject counts).
    """
    sel = build.section("selection")
    width = sel["beam_width"]
    rounds = sel["beam_rounds"] or build.n
    n = build.n
    evaluated = np.zeros(len(table), dtype=bool)
    counts = {"stability": 0, "singular": 0, "joint_limit": 0}
    one = np.int64(1)
    # moves: flip one axis (lift or ground it), or flip two adjacent axes (shift a lifted axis along
    # the body, or lift / ground an adjacent pair — the reduced table's unit)
    flips = np.concatenate((one << np.arange(n, dtype=np.int64), np.int64(3) << np.arange(n - 1, dtype=np.int64)))

    def evaluate(idx: np.ndarray) -> None:
        idx = np.unique(idx[(idx >= 0)])
        idx = idx[ok[idx] & ~evaluated[idx]]
        if not idx.size:
            return
        evaluated[idx] = True
        Jc, stable, full_rank, in_limits = predict_costs(build, table, idx, pred, controller, dt)
        good = stable & full_rank & in_limits & np.isfinite(Jc)
        counts["stability"] += int((~stable).sum())
        counts["singular"] += int((~full_rank).sum())
        counts["joint_limit"] += int((~in_limits).sum())
        J[idx[good]] = Jc[good]

    seeds = [0] + table.lookup(np.int64(3) << np.arange(n - 1, dtype=np.int64)).tolist()  # adjacent pairs
    if current is not None:
        seeds.append(table.index_of(current))
    seeds = np.asarray(seeds)
    evaluate(seeds)
    beam = np.asarray(sorted(set(seeds[seeds >= 0].tolist())))
    for _ in range(rounds):
        fin = np.flatnonzero(np.isfinite(J))
        if fin.size:
            beam_new = fin[np.argsort(J[fin], kind="stable")[:width]]
            if _ > 0 and np.array_equal(np.sort(beam_new), np.sort(beam)):
                break
            beam = beam_new
        nb = (table.codes[beam][:, None] ^ flips[None, :]).ravel()
        before = int(evaluated.sum())
        evaluate(table.lookup(nb))
        if int(evaluated.sum()) == before and fin.size:
            break
    return int(evaluated.sum()), counts
