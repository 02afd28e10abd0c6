"""The plant driven directly by the kinematic controller (no daemon, no CAN, no zenoh).

A reference for the HIL: it shows what the plant does when the inputs of `amrd.control` reach it exactly
(same selection, same control law, state read from the plant's ground truth), so that a HIL run's figures
can be told apart into "the plant" and "the daemon + the wire". Used by tests and by `amr-hil direct`.
"""
from __future__ import annotations

import numpy as np

from amrd.config import Build
from amrd.control.selection import Prediction, select_mode
from amrd.control.step import control_step
from amrd.model.modes import mode_table

from .plant import Plant


def drive(build: Build, plant: Plant, trajectory, duration: float, controller: str | None = None,
          rate_hz: float | None = None, limit_rates: bool = True) -> dict:
    """Run the closed loop for `duration` s; returns time series (t, w, w_d, phi, u, lifted, mode, s, V, d_min,
    clearance, margin)."""
    controller = controller or build.controller
    table = mode_table(build)
    dt = 1.0 / (rate_hz or build.rate_hz)
    per_switch = max(1, int(round(build.dT / dt)))
    n = build.n
    lifted = np.zeros(n, dtype=bool)
    mode, t_k = 0, 0.0
    rec = {k: [] for k in ("t", "w", "w_d", "phi", "u", "lifted", "mode", "s", "V", "d_min", "clearance", "margin")}
    steps = int(round(duration / dt))
    t0 = plant.t
    for i in range(steps):
        t = i * dt
        w, phi = plant.w(), plant.phi()
        obs, ov = plant.obstacle_positions(), plant.obstacle_velocities()
        if i % per_switch == 0:
            t_k = t
            sel = select_mode(build, table, Prediction(t_k, w, phi, trajectory, obs, ov), current=lifted,
                              controller=controller)
            mode, lifted = sel.index, sel.lifted
        w_d, wd_dot = trajectory(t)
        r = control_step(build, controller, t, t_k, w, phi, table.rows[mode], w_d, wd_dot, obs)
        u = np.asarray(r.u, dtype=float)
        if limit_rates:  # scale the whole vector (keeps the constraint equations), as the daemon does
            f = max(1.0, np.abs(u[:n]).max() / build.joint_rate_max,
                    (np.abs(u[n:]).max() / build.wheel_rate_max) if build.n_w else 0.0)
            u = u / f
        for j in range(n):
            plant.set_yaw_rate(j, u[j])
            plant.set_lift(j, bool(lifted[j]))
        for k in range(build.n_w):
            plant.set_wheel_rate(k, u[n + k])
        plant.step(dt)
        tr = plant.truth()
        for k, v in (("t", plant.t - t0), ("w", tr.w), ("w_d", trajectory(t + dt)[0]), ("phi", tr.phi), ("u", u),
                     ("lifted", lifted.copy()), ("mode", mode), ("s", float(r.s)), ("V", float(r.V)),
                     ("d_min", float(r.d_min)), ("clearance", tr.clearance), ("margin", tr.margin)):
            rec[k].append(v)
    return {k: np.asarray(v) for k, v in rec.items()}
