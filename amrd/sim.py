"""The paper's simulation (section 4) on the kinematic model: w_d = [0.01t, 0, pi], obstacle (-0.3, 0.01t - 0.1),
K = I, dT = 1 s. Pure computation; `amrd sim` prints and plots what it returns.

The controller is the robot's: every step goes through `amrd.control.supervisor.supervise` (switching at t_k
with the selection started at t_k - lead from the predicted state, the guards, the rate limits), and the
selection runs inline on the request, as the daemon's inline worker does. Only the plant differs: the
kinematic model integrated by explicit Euler with the command's u and w_dot.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .config import Build
from .control import supervisor as sv
from .control.selection import select_mode
from .control.trajectory import paper_trajectory
from .model.kinematics import joint_points
from .model.stability import stability_margin


def body_clearance(build: Build, w, phi, obstacles, radii) -> float:
    """min over the obstacles (k, 2) of the distance of the centre to the body's centre line (head and
    links, `joint_points`) less the radius (k,) [m]; < 0 is a collision (the HIL plant's `clearance`)."""
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 2)
    if not obstacles.shape[0]:
        return np.inf
    jp = joint_points(build, np.asarray(w, dtype=float), np.asarray(phi, dtype=float))
    a = np.vstack((np.asarray(w, dtype=float)[None, :2], jp[:-1]))
    ab = jp - a
    p = obstacles[:, None, :]  # (k, 1, 2) against the (n+1) segments
    tt = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d = np.hypot(*(a + tt[..., None] * ab - p).transpose(2, 0, 1)).min(axis=1)
    return float((d - np.asarray(radii, dtype=float).reshape(-1)).min())


def paper_obstacle(t: float):
    """Obstacle position (1, 2) and velocity (1, 2) of section 4.2."""
    return np.array([[-0.3, 0.01 * t - 0.1]]), np.array([[0.0, 0.01]])


def initial_shape(build: Build) -> np.ndarray:
    """Straight for a robot with active wheels; for a passive-wheel snake (n_w = 0) a straight body is
    singular (it cannot push itself along its own line), so it starts in a gentle zig-zag."""
    if build.n_w:
        return np.zeros(build.n)
    return 0.3 * (-1.0) ** np.arange(build.n)


@dataclass
class SimRun:
    """Time series of one run (T steps) and its summary. Shapes: t (T,), w/w_d (T,3), phi (T,n), u (T,m),
    lifted (T,n) bool, mode (T,) int, s/V/d_min/kappa/margin/u_scale (T,), obstacles (T,k,2). The series end
    at a stop request of the supervisor (summary `stop_reason`)."""

    series: dict
    summary: dict
    labels: list


_SERIES = ("t", "w", "w_d", "phi", "u", "lifted", "pitch", "mode", "s", "V", "d_min", "kappa", "margin",
           "u_scale", "obstacles", "clearance")


class _PitchServos:
    """The pitch servos as the plant models them: each axis' grip moves linearly between 1 (grounded) and 0
    (lifted) in limits.pitch_transition_s toward what `cmd.pitch` asks; the axis supports the body while its
    grip is >= 1/2. Counts the steps where that support differs from the rows the law uses, and the least
    CoG margin with the physical support."""

    def __init__(self, build: Build, dt: float):
        self.build = build
        self.stab_on = build.stability.enabled
        self.grip = np.ones(build.n)
        self.ramp = dt / max(build.pitch_transition_s, 1e-9)
        self.mismatch_steps = 0
        self.margin_min = math.inf

    def step(self, cmd, w, phi) -> None:
        self.grip += np.clip((~cmd.pitch).astype(float) - self.grip, -self.ramp, self.ramp)
        support = self.grip >= 0.5
        self.mismatch_steps += bool((support != ~cmd.lifted).any())
        if self.stab_on and not support.all():
            self.margin_min = min(self.margin_min, float(stability_margin(self.build, w, phi, ~support)))


def _summary(build: Build, controller: str, table, series: dict, steps: int, dt: float, count: dict,
             servos: _PitchServos) -> dict:
    """The summary figures of a run (see `simulate`) from its series and counters."""
    n = build.n
    T = len(series["t"])
    u = series["u"].reshape(T, build.m)
    jumps = np.abs(np.diff(u, axis=0))
    err = np.hypot(*(series["w"][:, :2] - series["w_d"][:, :2]).T) if T else np.zeros(0)
    after = series["d_min"][series["t"] >= build.dT - 1e-9] if T else np.zeros(0)
    coll = series["clearance"] < 0 if T else np.zeros(0, dtype=bool)
    collisions = int(np.count_nonzero(coll[1:] & ~coll[:-1]) + (1 if T and coll[0] else 0))
    sel_ms = count["sel_ms"]

    def fig(a, f):  # a figure of the recorded steps; None when there are none (a stop at the first step)
        return float(f(a)) if a.size else None
    return {
        "build": build.name,
        "controller": controller,
        "modes": table.kind,
        "n_modes": len(table),
        "duration_s": steps * dt,
        "dt_s": dt,
        "max_jump_phi_dot": float(jumps[:, :n].max()) if T > 1 else 0.0,
        "max_jump_rho_dot": float(jumps[:, n:].max()) if T > 1 and build.n_w else 0.0,
        "d_min_m": fig(series["d_min"], np.min),
        "d_min_after_m": fig(after, np.min),
        "head_error_max_m": fig(err, np.max),
        "head_error_final_m": fig(err, lambda e: e[-1]),
        "min_singularity": fig(series["s"], np.min),
        "collisions": collisions,
        "clearance_min_m": fig(series["clearance"], np.min) if T and np.isfinite(series["clearance"]).any() else None,
        "selections": count["selections"],
        "selection_fallbacks": count["fallbacks"],
        "selection_ms_median": float(np.median(sel_ms)) if sel_ms else 0.0,
        "stability_violations": count["violations"],
        "mode_switches": int((np.diff(series["mode"]) != 0).sum()) if T > 1 else 0,
        "max_abs_phi_dot": float(np.abs(u[:, :n]).max()) if T else 0.0,
        "max_abs_rho_dot": float(np.abs(u[:, n:]).max()) if T and build.n_w else 0.0,
        "rate_limited_steps": int(count["limited"]),
        "support_mismatch_s": servos.mismatch_steps * dt,
        "stability_margin_min_physical_m": servos.margin_min if math.isfinite(servos.margin_min) else None,
        "stop_reason": count["stop_reason"],
        "stopped_at_s": count["stop_t"],
    }


def simulate(build: Build, controller: str | None = None, modes: str | None = None, duration: float = 25.0,
             dt: float | None = None, trajectory=None, obstacle=paper_obstacle, progress=None,
             phi0=None, record: list | None = None, w0=None, obstacle_radius=None) -> SimRun:
    """Run the closed loop on the kinematic model. phi0 (n,) is the initial shape (default `initial_shape`),
    w0 (3,) the initial head pose (default w_d(0)); obstacle: t -> (positions (k,2), velocities (k,2)),
    called once per step; obstacle_radius (k,) [m] (None: points), in the cost (d_i to the edge) and in
    the collision count.

    record: if a list, every selection's input is appended to it as (Prediction, current lifted (n,) bool)
    — the recorded states of `amrd bench` (deterministic).

    Summary figures: d_min_m is the minimum of d_min over the whole run; d_min_after_m over t >= t_1 = dT,
    the first switching time at which a mode other than all grounded can be in force (the first interval
    runs all grounded), so it measures the avoidance and not the starting distance. max_abs_phi_dot <=
    limits.joint_rate by the supervisor's rate limits; rate_limited_steps counts the scaled steps;
    stability_violations the stability guard's trips (measured state unstable in the selected mode);
    collisions the episodes of an obstacle within its radius of the body's centre line (`body_clearance`
    < 0, as the HIL counts them), clearance_min_m the least clearance.

    The pitch servos are modelled as the plant does: each axis' grip moves linearly between 1 (grounded)
    and 0 (lifted) in limits.pitch_transition_s toward what `cmd.pitch` asks, and the axis supports the
    body while its grip is >= 1/2. support_mismatch_s is the time the physical support differs from the
    rows the law uses (the transition's cost; ~0 with control.lift_sequence 'centred'), and
    stability_margin_min_physical_m the least CoG margin with the physical support."""
    ctx = sv.Context.from_build(build, controller=controller, modes=modes)
    controller, table = ctx.controller, ctx.table
    trajectory = trajectory or paper_trajectory()
    dt = dt or 1.0 / build.rate_hz
    steps = int(round(duration / dt))
    n = build.n
    w = (trajectory(0.0)[0] if w0 is None else np.asarray(w0, dtype=float)).copy()
    phi = initial_shape(build) if phi0 is None else np.asarray(phi0, dtype=float).copy()
    st = sv.initial_state(ctx)
    servos = _PitchServos(build, dt)
    pending: dict = {}  # k -> the selection result for t_k
    rec = {k: [] for k in _SERIES}
    radii = None if obstacle_radius is None else np.asarray(obstacle_radius, dtype=float).reshape(-1)
    count = {"sel_ms": [], "selections": 0, "fallbacks": 0, "violations": 0, "limited": 0,
             "stop_reason": None, "stop_t": None}
    last_progress = time.monotonic()
    for i in range(steps):
        t = i * dt
        obs, obs_vel = obstacle(t)
        k_due = sv.switch_due(ctx, st, t)
        sel = pending.pop(k_due, None) if k_due is not None else None
        k_pitch = sv.pitch_window(ctx, st, t)
        cmd, st, events = sv.supervise(ctx, st, sv.TickInputs(t=t, w=w, phi=phi, obstacles=obs, obstacle_vel=obs_vel,
                                                              trajectory=trajectory, selection=sel,
                                                              next_selection=pending.get(k_pitch),
                                                              obstacle_radius=radii))
        count["violations"] += sum(1 for e in events if e.kind == "guard" and e.detail.get("guard") == "stability")
        if cmd.stopped:
            count["stop_reason"], count["stop_t"] = f"{cmd.guard}: {cmd.stop}", t
            break
        if cmd.request is not None:
            req = cmd.request
            if record is not None:
                record.append((req.prediction, req.current.copy()))
            r = select_mode(build, table, req.prediction, current=req.current, controller=controller)
            pending[req.k] = r
            count["sel_ms"].append(r.elapsed_ms)
            count["selections"] += 1
            count["fallbacks"] += r.fallback
        count["limited"] += cmd.u_scale < 1.0
        servos.step(cmd, w, phi)
        # the margin of the mode in force, for the record (the guard computes it only when something is lifted)
        margin = cmd.margin if np.isfinite(cmd.margin) or not servos.stab_on else float(stability_margin(build, w, phi, cmd.lifted))
        for k, v in (("t", t), ("w", w.copy()), ("w_d", cmd.w_d), ("phi", phi.copy()), ("u", cmd.u.copy()),
                     ("lifted", cmd.lifted.copy()), ("pitch", cmd.pitch.copy()), ("mode", st.mode), ("s", cmd.s),
                     ("V", cmd.V), ("d_min", cmd.d_min), ("kappa", cmd.kappa), ("margin", margin),
                     ("u_scale", cmd.u_scale), ("obstacles", obs),
                     ("clearance", body_clearance(build, w, phi, obs, np.zeros(len(obs)) if radii is None else radii))):
            rec[k].append(v)
        w = w + dt * cmd.w_dot
        phi = phi + dt * cmd.u[:n]
        if progress is not None and (time.monotonic() - last_progress > 0.2 or i == steps - 1):
            progress(i + 1, steps)
            last_progress = time.monotonic()
    series = {k: np.asarray(v) for k, v in rec.items()}
    series["mode_labels"] = [table.label(i) for i in range(len(table))]
    summary = _summary(build, controller, table, series, steps, dt, count, servos)
    return SimRun(series=series, summary=summary, labels=series["mode_labels"])
