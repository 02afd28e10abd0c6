"""The paper's simulation (section 4) on the kinematic model: w_d = [0.01t, 0, pi], obstacle (-0.3, 0.01t - 0.1),
K = I, dT = 1 s. Pure computation; `amrd sim` prints and plots what it returns.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .config import Build
from .control.selection import Prediction, select_mode
from .control.step import control_step
from .control.trajectory import paper_trajectory
from .model.modes import mode_table
from .model.stability import stability_margin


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
    lifted (T,n) bool, mode (T,) int, s/V/d_min/kappa/margin (T,), obstacles (T,k,2)."""

    series: dict
    summary: dict
    labels: list


def simulate(build: Build, controller: str | None = None, modes: str | None = None, duration: float = 25.0,
             dt: float | None = None, trajectory=None, obstacle=paper_obstacle, progress=None,
             phi0=None, record: list | None = None) -> SimRun:
    """Run the closed loop on the kinematic model. phi0 (n,) is the initial shape (default `initial_shape`).

    record: if a list, every selection's input is appended to it as (Prediction, current lifted (n,) bool)
    — the recorded states of `amrd bench` (deterministic)."""
    controller = controller or build.controller
    table = mode_table(build, modes)
    trajectory = trajectory or paper_trajectory()
    dt = dt or 1.0 / build.rate_hz
    steps = int(round(duration / dt))
    per_switch = max(1, int(round(build.dT / dt)))
    n, m = build.n, build.m
    w, _ = trajectory(0.0)
    w = w.copy()
    phi = initial_shape(build) if phi0 is None else np.asarray(phi0, dtype=float).copy()
    rho = np.zeros(build.n_w)
    lifted = np.zeros(n, dtype=bool)
    mode = 0
    t_k = 0.0
    rec = {k: [] for k in ("t", "w", "w_d", "phi", "u", "lifted", "mode", "s", "V", "d_min", "kappa", "margin", "obstacles")}
    sel_ms, selections, fallbacks, violations = [], 0, 0, 0
    last_progress = time.monotonic()
    for i in range(steps):
        t = i * dt
        obs, obs_vel = obstacle(t)
        if i % per_switch == 0:
            t_k = t
            pred = Prediction(t_k, w.copy(), phi.copy(), trajectory, obs, obs_vel)
            if record is not None:
                record.append((pred, lifted.copy()))
            sel = select_mode(build, table, pred, current=lifted, controller=controller)
            sel_ms.append(sel.elapsed_ms)
            selections += 1
            fallbacks += sel.fallback
            mode, lifted = sel.index, sel.lifted
        margin = float(stability_margin(build, w, phi, lifted)) if build.section("stability")["enabled"] else np.inf
        if margin <= build.section("stability")["margin_m"] and lifted.any():
            violations += 1  # measured state not statically stable in this mode: ground every axis at once
            mode, lifted = 0, np.zeros(n, dtype=bool)
            margin = float(stability_margin(build, w, phi, lifted))
        w_d, wd_dot = trajectory(t)
        rows = table.rows[mode]
        r = control_step(build, controller, t, t_k, w, phi, rows, w_d, wd_dot, obs)
        for k, v in (("t", t), ("w", w.copy()), ("w_d", w_d), ("phi", phi.copy()), ("u", r.u), ("lifted", lifted.copy()),
                     ("mode", mode), ("s", float(r.s)), ("V", float(r.V)), ("d_min", float(r.d_min)),
                     ("kappa", float(r.kappa)), ("margin", margin), ("obstacles", obs)):
            rec[k].append(v)
        w = w + dt * r.w_dot
        phi = phi + dt * r.u[:n]
        rho = rho + dt * r.u[n:]
        if progress is not None and (time.monotonic() - last_progress > 0.2 or i == steps - 1):
            progress(i + 1, steps)
            last_progress = time.monotonic()
    series = {k: np.asarray(v) for k, v in rec.items()}
    series["mode_labels"] = [table.label(i) for i in range(len(table))]
    u = series["u"]
    jumps = np.abs(np.diff(u, axis=0))
    err = np.hypot(*(series["w"][:, :2] - series["w_d"][:, :2]).T)
    summary = {
        "build": build.name,
        "controller": controller,
        "modes": table.kind,
        "n_modes": len(table),
        "duration_s": steps * dt,
        "dt_s": dt,
        "max_jump_phi_dot": float(jumps[:, :n].max()) if steps > 1 else 0.0,
        "max_jump_rho_dot": float(jumps[:, n:].max()) if steps > 1 and build.n_w else 0.0,
        "d_min_m": float(series["d_min"].min()),
        "head_error_max_m": float(err.max()),
        "head_error_final_m": float(err[-1]),
        "min_singularity": float(series["s"].min()),
        "selections": selections,
        "selection_fallbacks": fallbacks,
        "selection_ms_median": float(np.median(sel_ms)) if sel_ms else 0.0,
        "stability_violations": violations,
        "mode_switches": int((np.diff(series["mode"]) != 0).sum()),
        "max_abs_phi_dot": float(np.abs(u[:, :n]).max()),
        "max_abs_rho_dot": float(np.abs(u[:, n:]).max()) if build.n_w else 0.0,
    }
    return SimRun(series=series, summary=summary, labels=series["mode_labels"])
