"""The plant driven directly by the kinematic controller (no daemon, no CAN, no zenoh).

A reference for the HIL: it shows what the plant does when the commands of the supervisor
(`amrd.control.supervisor.supervise`: the same selection, control law, guards and rate limits as the
daemon) reach it exactly, with the state read from the plant's ground truth, so that a HIL run's figures
can be told apart into "the plant" and "the daemon + the wire". Used by tests and by `amr-hil direct`.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from amrd.build.config import Build
from amrd.control import supervisor as sv
from amrd.control.selection import select_mode

from hil.world.plant import Plant


def drive(build: Build, plant: Plant, trajectory, duration: float, controller: str | None = None,
          rate_hz: float | None = None, limit_rates: bool = True) -> dict:
    """Run the closed loop for `duration` s; returns time series (t, w, w_d, phi, u, lifted, mode, s, V, d_min,
    clearance, margin) and `stop` ('' or the supervisor's stop request that ended the run early).
    limit_rates=False lifts the joint and wheel rate limits (the plant's own limits still apply)."""
    ctx = sv.Context.from_build(build, controller=controller)
    if not limit_rates:
        ctx = replace(ctx, joint_rate_max=math.inf, wheel_rate_max=math.inf)
    dt = 1.0 / (rate_hz or build.rate_hz)
    n = build.n
    st = sv.initial_state(ctx)
    pending: dict = {}
    rec = {k: [] for k in ("t", "w", "w_d", "phi", "u", "lifted", "mode", "s", "V", "d_min", "clearance", "margin")}
    steps = int(round(duration / dt))
    t0 = plant.t
    stop = ""
    for i in range(steps):
        t = i * dt
        w, phi = plant.w(), plant.phi()
        obs, ov = plant.obstacle_positions(), plant.obstacle_velocities()
        k = sv.switch_due(ctx, st, t)
        sel = pending.pop(k, None) if k is not None else None
        k_pitch = sv.pitch_window(ctx, st, t)
        cmd, st, _ = sv.supervise(ctx, st, sv.TickInputs(t=t, w=w, phi=phi, obstacles=obs, obstacle_vel=ov,
                                                         trajectory=trajectory, selection=sel,
                                                         next_selection=pending.get(k_pitch)))
        if cmd.request is not None:
            req = cmd.request
            pending[req.k] = select_mode(build, ctx.table, req.prediction, current=req.current,
                                         controller=ctx.controller)
        u = cmd.u
        for j in range(n):
            plant.set_yaw_rate(j, u[j])
            plant.set_lift(j, bool(cmd.pitch[j]))
        for j in range(build.n_w):
            plant.set_wheel_rate(j, u[n + j])
        plant.step(dt)
        if cmd.stopped:
            stop = f"{cmd.guard}: {cmd.stop}"
            break
        tr = plant.truth()
        for key, v in (("t", plant.t - t0), ("w", tr.w), ("w_d", trajectory(t + dt)[0]), ("phi", tr.phi), ("u", u),
                       ("lifted", cmd.lifted.copy()), ("mode", st.mode), ("s", cmd.s), ("V", cmd.V),
                       ("d_min", cmd.d_min), ("clearance", tr.clearance), ("margin", tr.margin)):
            rec[key].append(v)
    out = {key: np.asarray(v) for key, v in rec.items()}
    out["stop"] = stop
    return out
