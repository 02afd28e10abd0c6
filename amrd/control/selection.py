"""Mode selection (27)-(28): predict the closed loop (21)+(23) over [t_k, t_k + dT] for every admissible
candidate at once (batched over the candidate axis), then pick the lowest
J = varphi(q_hat(t_{k+1})) + integral of Gamma, under the static-stability and practicality constraints.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from amrd.build.config import Build
from amrd.model.modes import ModeTable, practical
from amrd.control.inputs import wrap
from amrd.control.step import control_step


@dataclass
class Prediction:
    """Everything the selector needs at t_k. obstacles / obstacle_vel (k, 2); trajectory: t -> (w_d, wd_dot);
    obstacle_radius (k,) [m] or None (point obstacles)."""

    t_k: float
    w: np.ndarray
    phi: np.ndarray
    trajectory: object
    obstacles: np.ndarray
    obstacle_vel: np.ndarray
    obstacle_radius: np.ndarray | None = None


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
                  dt: float | None = None, integrator: str | None = None, check_dt: float | None = None,
                  exact_w: bool = True):
    """Integrate the closed loop for the candidate modes `cand` (indices, (C,)).

    Returns J (C,), stable (C,) bool, full_rank (C,) bool, in_limits (C,) bool.

    The head pose needs no integration: in every full-rank mode the grounded constraints give
    w_dot = v = wd_dot - K (w - w_d) exactly (eq 23; A_sigma w_dot = B_sigma u with B_sigma u = A_sigma v for
    both controllers, the sub-task term lying in the null space of B_sigma), so w - w_d decays as
    exp(-K (t - t_k)) and is the same for every candidate. Only phi is integrated: explicit Euler
    (selection.integrator 'euler') or Heun ('heun', second order, two control_step calls per step) at
    the prediction step, with kappa(t) and the obstacle's constant-velocity motion. J = integral of
    V by the trapezoid rule on the step poses, the end pose included. exact_w=False integrates w with
    the same scheme as phi instead (from the w_dot the constraints give; the fine reference of
    `amrd bench` uses it, an independent check of the closed form).

    Constraints, the same whatever the step: full rank at every evaluation; joint limits after every
    step; static stability (margin > stability.margin_m + stability.selection_cushion_m) at the start pose t_k (the mode is in force from t_k on: a candidate already
    unstable there would only trip the tick's stability guard), at the check instants
    t_k + j check_dt (selection.check_dt) and at t_k + dT, inside the `control_step` call that computes
    the next step (same kinematics). The first evaluation is shared by all candidates (same pose at
    t_k). A candidate is dropped from the batch as soon as it fails a check: its J is then inf and only
    the reasons found up to then are flagged.
    """
    sel = build.selection
    dt = dt or sel.prediction_dt
    steps = max(1, int(round(build.dT / dt)))
    h = build.dT / steps
    check_dt = check_dt or sel.check_dt or h
    # step i ends at (i+1) h; it is a check instant when it reaches the next multiple of check_dt
    slot = np.floor((np.arange(steps + 1) * h) / check_dt + 1e-9)
    check_at = np.diff(slot) > 0  # (steps,) the pose after step i is checked
    check_at[-1] = True
    n = build.n
    C = cand.shape[0]
    J_out = np.full(C, np.inf)
    stable_out = np.ones(C, dtype=bool)
    rank_out = np.ones(C, dtype=bool)
    limits_out = np.ones(C, dtype=bool)
    alive = np.arange(C)
    rows = table.rows[cand]
    t_k = pred.t_k
    w0 = np.asarray(pred.w, dtype=float)  # (3,) at t_k, shared by every candidate
    phi = np.asarray(pred.phi, dtype=float)
    J = np.zeros(C)
    check_stab = build.stability.enabled
    # the margin required at the check instants: the guard's margin_m plus a cushion for the prediction's
    # error and for the dips between check instants (the tick's guard trips at margin_m itself)
    margin = build.stability.margin_m + build.stability.selection_cushion_m
    use_gamma = sel.gamma == "V"
    rank_tol = sel.rank_tol
    qmax = build.joint_angle_max
    heun = (integrator or sel.integrator) == "heun"
    traj = pred.trajectory
    K = np.asarray(build.K, dtype=float)
    wd0, _ = traj(t_k)
    e0 = w0 - wd0
    e0[2] = wrap(e0[2])

    def pose_w(t):  # exact head pose of every full-rank mode at t, and the reference at t
        w_d, wd_dot = traj(t)
        return w_d + np.exp(-K * (t - t_k)) * e0, w_d, wd_dot

    w = w0
    w_d, wd_dot = traj(t_k)
    check_next = True  # the start pose t_k is checked too
    for i in range(steps):
        t = t_k + i * h
        t1 = t + h
        with_margin = check_stab and check_next
        obs = pred.obstacles + pred.obstacle_vel * (t - t_k)
        r = control_step(build, controller, t, t_k, w, phi, rows, w_d, wd_dot, obs, margin=with_margin, head=not exact_w,
                         radii=pred.obstacle_radius)
        ok = r.s > rank_tol
        rank_out[alive[~ok]] = False
        if use_gamma:
            J = J + ((0.5 if i == 0 else 1.0) * h) * r.V  # trapezoid: V_0/2 + V_1 + ... + V_{N-1} + V_N/2
        if with_margin:
            ok_stab = r.margin > margin  # the pose after step i-1
            stable_out[alive[~ok_stab]] = False
            ok = ok & ok_stab
        if exact_w:
            w1, w_d1, wd_dot1 = pose_w(t1)
        else:
            w_d1, wd_dot1 = traj(t1)
        if heun:
            obs1 = pred.obstacles + pred.obstacle_vel * (t1 - t_k)
            wp = w1 if exact_w else w + h * r.w_dot
            rp = control_step(build, controller, t1, t_k, wp, phi + h * r.u[..., :n], rows, w_d1, wd_dot1, obs1,
                              head=not exact_w, radii=pred.obstacle_radius)
            ok_p = rp.s > rank_tol
            rank_out[alive[~ok_p]] = False
            ok = ok & ok_p
            phi = phi + (0.5 * h) * (r.u[..., :n] + rp.u[..., :n])
            w = w1 if exact_w else w + (0.5 * h) * (r.w_dot + rp.w_dot)
        else:
            phi = phi + h * r.u[..., :n]
            w = w1 if exact_w else w + h * r.w_dot
        w_d, wd_dot = w_d1, wd_dot1
        ok_lim = np.abs(phi).max(axis=-1) <= qmax
        limits_out[alive[~ok_lim]] = False
        ok = ok & ok_lim
        check_next = bool(check_at[i])
        if not ok.all():
            alive, rows, phi, J = alive[ok], rows[ok], phi[ok], J[ok]
            if w.ndim > 1:
                w = w[ok]
            if alive.size == 0:
                return J_out, stable_out, rank_out, limits_out
    # the end pose t_k + dT: stability, V (trapezoid end point), terminal cost — from the same control_step
    obs = pred.obstacles + pred.obstacle_vel * build.dT
    r = control_step(build, controller, t_k + build.dT, t_k, w, phi, rows, w_d, wd_dot, obs, margin=check_stab, head=False,
                     radii=pred.obstacle_radius)
    V_end = r.V
    if check_stab:
        ok_stab = r.margin > margin
        stable_out[alive[~ok_stab]] = False
        alive, J, V_end = alive[ok_stab], J[ok_stab], V_end[ok_stab]
    if alive.size:
        if use_gamma:
            J = J + (0.5 * h) * V_end
        if sel.phi == "V":
            J = J + V_end
    J_out[alive] = J
    return J_out, stable_out, rank_out, limits_out


def select_mode(build: Build, table: ModeTable, pred: Prediction, current: np.ndarray | None = None,
                controller: str | None = None, dt: float | None = None, strategy: str | None = None,
                integrator: str | None = None, check_dt: float | None = None, exact_w: bool = True) -> Selection:
    """Eq (27): the admissible candidate of `table` with the lowest J. Mode 0 (all grounded) is the fallback.

    strategy (default: the build's selection.strategy): 'exhaustive' predicts every practical
    candidate; 'beam' (full tables only, else exhaustive) does not enumerate the table, see
    `_beam_candidates`. J (N,) is inf for rejected and for never-evaluated candidates.
    """
    t0 = time.perf_counter()
    controller = controller or build.controller
    sel = build.selection
    strategy = strategy or sel.strategy
    N = len(table)
    J = np.full(N, np.inf)
    ok = practical(build, table.lifted, current)
    rejected = {"practicality": int((~ok).sum())}
    if strategy == "beam" and table.kind == "full":
        n_eval, counts = _beam_search(build, table, pred, current, controller, ok, J,
                                      dict(dt=dt, integrator=integrator, check_dt=check_dt, exact_w=exact_w))
        rejected.update(counts)
    else:
        cand = np.flatnonzero(ok)
        n_eval = int(cand.size)
        if cand.size:
            Jc, stable, full_rank, in_limits = predict_costs(build, table, cand, pred, controller, dt, integrator,
                                                             check_dt, exact_w)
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


def _beam_search(build: Build, table: ModeTable, pred: Prediction, current, controller: str, ok: np.ndarray,
                 J: np.ndarray, opts: dict) -> tuple[int, dict]:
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
    sel = build.selection
    width = sel.beam_width
    rounds = sel.beam_rounds or build.n
    n = build.n
    evaluated = np.zeros(len(table), dtype=bool)
    counts = {"stability": 0, "singular": 0, "joint_limit": 0}
    one = np.int64(1)
    # moves: flip one axis (lift or ground it), or flip two adjacent axes (shift a lifted axis along
    # the body, or lift / ground an adjacent pair — the reduced table's unit)
    flips = np.concatenate((one << np.arange(n, dtype=np.int64), np.int64(3) << np.arange(n - 1, dtype=np.int64)))
    # screening: the rounds rank with a coarse prediction (Euler at beam_screen_dt, the same check
    # instants), unless the caller asked for a specific prediction (the bench's fine reference)
    screen_dt = sel.beam_screen_dt
    screen = screen_dt is not None and opts.get("dt") is None and opts.get("integrator") is None
    S = np.full(len(table), np.inf) if screen else J  # the ranking of the rounds
    sopts = dict(opts, dt=screen_dt, integrator="euler",
                 check_dt=opts.get("check_dt") or sel.check_dt or build.dT / max(1, int(round(build.dT / sel.prediction_dt)))) \
        if screen else opts

    def predict(idx, o, out):
        Jc, stable, full_rank, in_limits = predict_costs(build, table, idx, pred, controller, **o)
        good = stable & full_rank & in_limits & np.isfinite(Jc)
        out[idx] = np.inf
        out[idx[good]] = Jc[good]
        return stable, full_rank, in_limits

    def evaluate(idx: np.ndarray) -> None:
        idx = np.unique(idx[(idx >= 0)])
        idx = idx[ok[idx] & ~evaluated[idx]]
        if not idx.size:
            return
        evaluated[idx] = True
        stable, full_rank, in_limits = predict(idx, sopts, S)
        if not screen:
            counts["stability"] += int((~stable).sum())
            counts["singular"] += int((~full_rank).sum())
            counts["joint_limit"] += int((~in_limits).sum())

    seeds = [0] + table.lookup(np.int64(3) << np.arange(n - 1, dtype=np.int64)).tolist()  # adjacent pairs
    if current is not None:
        seeds.append(table.index_of(current))
    seeds = np.asarray(seeds)
    evaluate(seeds)
    beam = np.asarray(sorted(set(seeds[seeds >= 0].tolist())))
    for _ in range(rounds):
        fin = np.flatnonzero(np.isfinite(S))
        if fin.size:
            beam_new = fin[np.argsort(S[fin], kind="stable")[:width]]
            if _ > 0 and np.array_equal(np.sort(beam_new), np.sort(beam)):
                break
            beam = beam_new
        nb = (table.codes[beam][:, None] ^ flips[None, :]).ravel()
        before = int(evaluated.sum())
        evaluate(table.lookup(nb))
        if int(evaluated.sum()) == before and fin.size:
            break
    if screen:  # final ranking: the best screened candidates (and all grounded) with the default prediction
        fin = np.flatnonzero(np.isfinite(S))
        final = np.unique(np.concatenate((fin[np.argsort(S[fin], kind="stable")[: sel.beam_final]], [0])))
        final = final[ok[final]]
        if final.size:
            stable, full_rank, in_limits = predict(final, opts, J)
            counts["stability"] += int((~stable).sum())
            counts["singular"] += int((~full_rank).sum())
            counts["joint_limit"] += int((~in_limits).sum())
    return int(evaluated.sum()), counts
