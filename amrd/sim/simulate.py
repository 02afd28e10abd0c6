"""The paper's simulation (section 4) on the kinematic model: w_d = [0.01t, 0, pi], obstacle (-0.3, 0.01t - 0.1),
K = I, dT = 1 s. Pure computation; `amrd sim` prints and plots what it returns.

The controller is the robot's: every step goes through `amrd.control.supervisor.supervise` (switching at t_k
with the selection started at t_k - lead from the predicted state, the guards, the rate limits), and the
selection runs inline on the request, as the daemon's inline worker does. Only the plant differs: the
kinematic model integrated by explicit Euler with the command's u and w_dot. `PAPER_PRESET` with
select_at='t_k' is the paper's configuration instead of the robot's (`amrd sim --paper`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from amrd.build.config import Build
from amrd.control import supervisor as sv
from amrd.control.selection import select_mode
from amrd.control.trajectory import paper_trajectory
from amrd.sim.metrics import clearance, run_metrics
from amrd.sim.preset import PAPER_PRESET  # noqa: F401  (the simulator's paper settings)
from amrd.model.stability import stability_margin


SELECT_AT = ("lead", "t_k")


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
    lifted (T,n) bool, mode (T,) int, s/V/d_min/kappa/margin/u_scale (T,), obstacles (T,k,2), clearance (T,)
    (the footprint's, `amrd.sim.metrics.clearance`). The series end
    at a stop request of the supervisor (summary `stop_reason`)."""

    series: dict
    summary: dict
    labels: list


_SERIES = ("t", "w", "w_d", "phi", "u", "lifted", "pitch", "mode", "s", "V", "d_min", "kappa", "margin",
           "u_scale", "obstacles")  # recorded per step; `clearance` (T,) is computed from them at the end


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
             servos: _PitchServos, radii) -> dict:
    """The summary figures of a run (see `simulate`; the shared ones from `amrd.sim.metrics.run_metrics`)."""
    n = build.n
    T = len(series["t"])
    u = series["u"].reshape(T, build.m)
    err = np.hypot(*(series["w"][:, :2] - series["w_d"][:, :2]).T) if T else np.zeros(0)
    shared = run_metrics(build, series["t"], series["w"], series["phi"], u, series["mode"], series["obstacles"], radii,
                         c=series["clearance"])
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
        **shared,
        "head_error_max_m": fig(err, np.max),
        "head_error_final_m": fig(err, lambda e: e[-1]),
        "min_singularity": fig(series["s"], np.min),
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


def _select(build: Build, table, prediction, current, controller: str, count: dict, record):
    """One selection inline, counted (and recorded for `amrd bench` when `record` is a list)."""
    if record is not None:
        record.append((prediction, np.array(current, dtype=bool)))
    r = select_mode(build, table, prediction, current=current, controller=controller)
    count["sel_ms"].append(r.elapsed_ms)
    count["selections"] += 1
    count["fallbacks"] += r.fallback
    return r


def _record(rec: dict, build: Build, servos, t: float, w, phi, cmd, mode: int, obs) -> None:
    """One step's row of the series (copies of the state arrays)."""
    # the margin of the mode in force, for the record (the guard computes it only when something is lifted)
    margin = cmd.margin if np.isfinite(cmd.margin) or not servos.stab_on else float(stability_margin(build, w, phi, cmd.lifted))
    for k, v in (("t", t), ("w", w.copy()), ("w_d", cmd.w_d), ("phi", phi.copy()), ("u", cmd.u.copy()),
                 ("lifted", cmd.lifted.copy()), ("pitch", cmd.pitch.copy()), ("mode", mode), ("s", cmd.s),
                 ("V", cmd.V), ("d_min", cmd.d_min), ("kappa", cmd.kappa), ("margin", margin),
                 ("u_scale", cmd.u_scale), ("obstacles", obs)):
        rec[k].append(v)


def _series(build: Build, table, rec: dict, radii) -> dict:
    """The recorded rows as arrays, with the footprint's clearance and the mode labels."""
    series = {k: np.asarray(v) for k, v in rec.items()}
    if not len(series["t"]):  # a stop at the first step: empty series of the right shapes
        series.update(w=np.zeros((0, 3)), phi=np.zeros((0, build.n)), u=np.zeros((0, build.m)),
                      obstacles=np.zeros((0, 0, 2)))
    series["clearance"] = clearance(build, series["w"], series["phi"], series["obstacles"], radii)
    series["mode_labels"] = [table.label(i) for i in range(len(table))]
    return series


def simulate(build: Build, controller: str | None = None, modes: str | None = None, duration: float = 25.0,
             dt: float | None = None, trajectory=None, obstacle=paper_obstacle, progress=None,
             phi0=None, record: list | None = None, w0=None, obstacle_radius=None, select_at: str = "lead") -> SimRun:
    """Run the closed loop on the kinematic model. phi0 (n,) is the initial shape (default `initial_shape`),
    w0 (3,) the initial head pose (default w_d(0)); obstacle: t -> (positions (k,2), velocities (k,2)),
    called once per step; obstacle_radius (k,) [m] (None: points), in the cost (d_i to the edge) and in
    the collision count.

    select_at: 'lead' (the robot's: the selection for t_k starts at t_k - realtime.selection_lead_s from the
    state predicted to t_k, the first interval [t_0, t_1) runs all grounded) or 't_k' (the paper's: at
    every t_k, t_0 included, from the state measured at t_k; the selection result is in force from that
    tick on, as if it took no time).

    record: if a list, every selection's input is appended to it as (Prediction, current lifted (n,) bool)
    — the recorded states of `amrd bench` (deterministic).

    Summary figures: the shared ones of `amrd.sim.metrics.run_metrics` (docs/metrics.md: clearance_min_m and
    collisions of the footprint, d_min_m of eq (29), avoidance_clearance_min_m from t_2 on, the jumps at
    the switching ticks and the whole-run maxima), and the simulator's own: max_abs_phi_dot <=
    limits.joint_rate by the supervisor's rate limits; rate_limited_steps counts the scaled steps;
    stability_violations the stability guard's trips (measured state unstable in the selected mode).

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
    if select_at not in SELECT_AT:
        raise ValueError(f"select_at: got {select_at!r}, expected one of {SELECT_AT}")
    at_tk = select_at == "t_k"
    st = sv.initial_state(ctx)
    if at_tk:
        st = replace(st, k=-1)  # t_0 is a switching time too: its selection sets the first mode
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
        if at_tk and k_due is not None:  # the selection for t_k from the state measured at t_k
            now = sv.predict_state(ctx, k_due, t, w, phi, np.zeros(3), np.zeros(build.m), trajectory, obs, obs_vel,
                                   obstacle_radius=radii)
            pending[k_due] = _select(build, table, now, st.lifted, controller, count, record)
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
        if cmd.request is not None and not at_tk:
            req = cmd.request
            pending[req.k] = _select(build, table, req.prediction, req.current, controller, count, record)
        count["limited"] += cmd.u_scale < 1.0
        servos.step(cmd, w, phi)
        _record(rec, build, servos, t, w, phi, cmd, st.mode, obs)
        w = w + dt * cmd.w_dot
        phi = phi + dt * cmd.u[:n]
        if progress is not None and (time.monotonic() - last_progress > 0.2 or i == steps - 1):
            progress(i + 1, steps)
            last_progress = time.monotonic()
    series = _series(build, table, rec, radii)
    summary = _summary(build, controller, table, series, steps, dt, count, servos, radii)
    return SimRun(series=series, summary=summary, labels=series["mode_labels"])
