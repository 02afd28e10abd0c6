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
    steps, h, check_at = _step_grid(build, dt or sel.prediction_dt, check_dt)
    C = cand.shape[0]
    out = _Outcome(C)
    run = _Batch(alive=np.arange(C), rows=table.rows[cand], phi=np.asarray(pred.phi, dtype=float),
                 w=np.asarray(pred.w, dtype=float), J=np.zeros(C))  # w (3,) at t_k, shared by every candidate
    p = _Problem(build, controller, pred, h, exact_w, heun=(integrator or sel.integrator) == "heun")
    w_d, wd_dot = pred.trajectory(pred.t_k)
    check_next = True  # the start pose t_k is checked too
    for i in range(steps):
        ok, w_d, wd_dot = _advance(p, run, out, i, w_d, wd_dot, p.check_stab and check_next)
        check_next = bool(check_at[i])
        if not ok.all():
            run.keep(ok)
            if run.alive.size == 0:
                return out.result()
    _end_cost(p, run, out, w_d, wd_dot)
    return out.result()


def _step_grid(build: Build, dt: float, check_dt: float | None):
    """(steps, h, check_at): `steps` prediction steps of h over dT; check_at[i]: the pose after step i is a
    check instant (it reaches the next multiple of check_dt; the last one always)."""
    steps = max(1, int(round(build.dT / dt)))
    h = build.dT / steps
    check_dt = check_dt or build.selection.check_dt or h
    slot = np.floor((np.arange(steps + 1) * h) / check_dt + 1e-9)
    check_at = np.diff(slot) > 0
    check_at[-1] = True
    return steps, h, check_at


class _Outcome:
    """What predict_costs returns, for all C candidates: J (inf until a candidate's end), and the checks
    each one failed (a flag is cleared at the first failure of its reason)."""

    def __init__(self, C: int):
        self.J = np.full(C, np.inf)
        self.stable = np.ones(C, dtype=bool)
        self.full_rank = np.ones(C, dtype=bool)
        self.in_limits = np.ones(C, dtype=bool)

    def result(self):
        return self.J, self.stable, self.full_rank, self.in_limits


@dataclass
class _Batch:
    """The candidates still in the prediction: their indices into the outcome, mode rows, joint angles,
    head pose ((3,) while shared, (C, 3) when integrated per candidate) and J so far."""

    alive: np.ndarray
    rows: np.ndarray
    phi: np.ndarray
    w: np.ndarray
    J: np.ndarray

    def keep(self, ok: np.ndarray) -> None:
        self.alive, self.rows, self.phi, self.J = self.alive[ok], self.rows[ok], self.phi[ok], self.J[ok]
        if self.w.ndim > 1:
            self.w = self.w[ok]


class _Problem:
    """The constants of one prediction: the build's thresholds, the trajectory and the head's closed form."""

    def __init__(self, build: Build, controller: str, pred: Prediction, h: float, exact_w: bool, heun: bool):
        sel = build.selection
        self.build, self.controller, self.pred, self.h, self.exact_w, self.heun = build, controller, pred, h, exact_w, heun
        self.n = build.n
        self.check_stab = build.stability.enabled
        # the margin required at the check instants: the guard's margin_m plus a cushion for the prediction's
        # error and for the dips between check instants (the tick's guard trips at margin_m itself)
        self.margin = build.stability.margin_m + build.stability.selection_cushion_m
        self.use_gamma = sel.gamma == "V"
        self.phi_V = sel.phi == "V"
        self.rank_tol = sel.rank_tol
        self.qmax = build.joint_angle_max
        self.K = np.asarray(build.K, dtype=float)
        wd0, _ = pred.trajectory(pred.t_k)
        self.e0 = np.asarray(pred.w, dtype=float) - wd0
        self.e0[2] = wrap(self.e0[2])

    def obstacles(self, t: float) -> np.ndarray:
        """The obstacles at t, moving at constant velocity from t_k."""
        return self.pred.obstacles + self.pred.obstacle_vel * (t - self.pred.t_k)

    def pose_w(self, t: float):
        """The exact head pose of every full-rank mode at t (eq 23), and the reference at t."""
        w_d, wd_dot = self.pred.trajectory(t)
        return w_d + np.exp(-self.K * (t - self.pred.t_k)) * self.e0, w_d, wd_dot

    def step(self, t: float, w, phi, rows, w_d, wd_dot, obs, margin: bool, head: bool):
        return control_step(self.build, self.controller, t, self.pred.t_k, w, phi, rows, w_d, wd_dot, obs,
                            margin=margin, head=head, radii=self.pred.obstacle_radius)


def _advance(p: _Problem, run: _Batch, out: _Outcome, i: int, w_d, wd_dot, with_margin: bool):
    """Prediction step i, [t, t + h]: V into J (trapezoid), the rank and (at a check instant) the margin
    of the pose at t, phi (and w when not exact) integrated by Euler or Heun, the joint limits after the
    step. Returns (ok per alive candidate, w_d and wd_dot at t + h)."""
    h, n = p.h, p.n
    t = p.pred.t_k + i * h
    t1 = t + h
    r = p.step(t, run.w, run.phi, run.rows, w_d, wd_dot, p.obstacles(t), with_margin, not p.exact_w)
    ok = r.s > p.rank_tol
    out.full_rank[run.alive[~ok]] = False
    if p.use_gamma:
        run.J = run.J + ((0.5 if i == 0 else 1.0) * h) * r.V  # trapezoid: V_0/2 + V_1 + ... + V_{N-1} + V_N/2
    if with_margin:
        ok_stab = r.margin > p.margin  # the pose after step i-1
        out.stable[run.alive[~ok_stab]] = False
        ok = ok & ok_stab
    if p.exact_w:
        w1, w_d1, wd_dot1 = p.pose_w(t1)
    else:
        w_d1, wd_dot1 = p.pred.trajectory(t1)
    if p.heun:
        wp = w1 if p.exact_w else run.w + h * r.w_dot
        rp = p.step(t1, wp, run.phi + h * r.u[..., :n], run.rows, w_d1, wd_dot1, p.obstacles(t1), False,
                    not p.exact_w)
        ok_p = rp.s > p.rank_tol
        out.full_rank[run.alive[~ok_p]] = False
        ok = ok & ok_p
        run.phi = run.phi + (0.5 * h) * (r.u[..., :n] + rp.u[..., :n])
        run.w = w1 if p.exact_w else run.w + (0.5 * h) * (r.w_dot + rp.w_dot)
    else:
        run.phi = run.phi + h * r.u[..., :n]
        run.w = w1 if p.exact_w else run.w + h * r.w_dot
    ok_lim = np.abs(run.phi).max(axis=-1) <= p.qmax
    out.in_limits[run.alive[~ok_lim]] = False
    return ok & ok_lim, w_d1, wd_dot1


def _end_cost(p: _Problem, run: _Batch, out: _Outcome, w_d, wd_dot) -> None:
    """The end pose t_k + dT: stability, V (trapezoid end point), terminal cost — from one control_step."""
    obs = p.pred.obstacles + p.pred.obstacle_vel * p.build.dT
    r = p.step(p.pred.t_k + p.build.dT, run.w, run.phi, run.rows, w_d, wd_dot, obs, p.check_stab, False)
    alive, J, V_end = run.alive, run.J, r.V
    if p.check_stab:
        ok_stab = r.margin > p.margin
        out.stable[alive[~ok_stab]] = False
        alive, J, V_end = alive[ok_stab], J[ok_stab], V_end[ok_stab]
    if alive.size:
        if p.use_gamma:
            J = J + (0.5 * p.h) * V_end
        if p.phi_V:
            J = J + V_end
    out.J[alive] = J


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
