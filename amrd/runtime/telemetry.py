"""The documents the daemon publishes about itself: telemetry (`amr/R/state`, zenoh.telemetry_hz),
status (the `status` command's reply) and config (`amr/R/config`). Fields: docs/zenoh-api.md.

Pure functions of a read-only view of the daemon (`d`: any object with the attributes used below), so
the tick only decides when to publish. The telemetry document is built from a `snapshot` of the tick's
values (references, no statistics), off the loop thread (amrd.runtime.publisher).
"""
from __future__ import annotations

import math

import numpy as np

from amrd import payloads as pl
from amrd.runtime import interpreter
from amrd.runtime.machine import RUNNING


def f(x):
    """JSON-safe float (inf/nan -> None)."""
    x = float(x)
    return x if math.isfinite(x) else None


def fl(a):
    """The values of `a` as a JSON-safe list of floats (inf/nan -> None), through one tolist() (no numpy scalar
    per value)."""
    isfinite = math.isfinite
    return [x if isfinite(x) else None for x in np.asarray(a, dtype=float).ravel().tolist()]


def kinds_compact(kd: dict | None) -> dict | None:
    """The split's kinds (amrd.runtime.ticksplit.kinds) for the status reply: figures to 0.1 µs; None before the
    first tick."""
    if not kd or len(kd) < 2:  # the tail alone: no tick recorded yet
        return None
    return {k: {kk: round(vv, 1) if isinstance(vv, float) else vv for kk, vv in v.items()} for k, v in kd.items()}


def config_doc(build) -> dict:
    return {"v": pl.PAYLOAD_VERSION, "build": build.raw}


def status_doc(d, now: float) -> dict:
    st = d.stats
    r = d.reading
    return {
        "state": d.state, "faults": list(d.faults), "stop_reason": d.stop_reason,
        "fault_reason": d.fault_reason, "mode": int(d.mode), "mode_label": d.table.label(d.mode),
        "lifted": [bool(x) for x in d.lifted], "pose_age_s": f(d.pose_guard.age(now)),
        "pose_seq": d.pose_seq, "pose_clock": d.intake.clock.report(),
        "trajectory": d.trajectory.describe() if d.trajectory else d.traj_spec,
        "counters": {**dict(d.counters), **{f"can_{k}": v for k, v in (r.counters if r else {}).items()},
                     **{f"net_{k}": v for k, v in d.net.counters().items() if k != "last_error"}},
        "timing": {"ticks": st["ticks"], "overruns": st["overruns"], "skipped": st["skipped"],
                   "lateness_us": st["lateness_us"], "tick_us": st["tick_us"], "pose_to_can_us": st["pose_to_can_us"],
                   "feedback_age_us": st["feedback_age_us"]},
        "tick_kinds": kinds_compact(st["tick_split_us"].get("kinds")),
        "selection": st["selection"], "realtime": d.realtime_report, "build": d.build.name,
        "rate_hz": d.build.rate_hz, "nodes": d.node_table(now), "interpreter": interpreter.report(),
    }


class _Age:
    """The pose age taken at the snapshot: the `pose_guard.age(now)` telemetry_doc reads."""

    __slots__ = ("age_s",)

    def __init__(self, age_s: float):
        self.age_s = age_s

    def age(self, now: float) -> float:
        return self.age_s


class Snapshot:
    """What `telemetry_doc` reads of the daemon, taken at one tick (`snapshot`): the names of the daemon's own
    views, in slots (no per-snapshot dict)."""

    __slots__ = ("reading", "n", "n_w", "loop", "t_open", "t_start", "state", "w", "w_d", "u", "u_scale", "mode",
                 "table", "lifted", "s", "V", "d_min", "kappa", "margin", "obstacles", "obstacle_vel", "faults",
                 "stop_reason", "pose_guard", "pose_seq", "ticks", "tick_ring", "feedback_age", "pose_clock",
                 "t_wall", "sel_last_ms", "sel_fallback", "sel_late", "selector")


_NEW = object.__new__


def snapshot(d, now: float) -> Snapshot:
    """What telemetry_doc reads of the daemon `d` at `now`, taken on the loop thread: references to values
    the tick replaces rather than mutates (the reading, w, w_d, u, lifted, the obstacle lists), the
    scalars, and the rings themselves (their statistics are computed by the reader); the pose clock and the
    selector by reference too (their reports are read by the reader: a few floats, at worst of a later tick).
    Read from the daemon's rooms (its supervisor state, intake, machine state) rather than through its views,
    into slots: about half the cost of a namespace of keywords when the tick's caches are cold."""
    sup, it, ms = d.sup, d.intake, d.ms
    x = _NEW(Snapshot)
    x.reading, x.n, x.n_w, x.loop, x.t_open, x.t_start = d.reading, d.n, d.n_w, d.loop, d.t_open, d.t_start
    x.state, x.stop_reason, x.faults = ms.state, ms.stop_reason, list(d.faults)
    x.w, x.pose_seq, x.obstacles, x.obstacle_vel = it.w, it.pose_seq, it.obstacles, it.obstacle_vel
    x.pose_guard, x.pose_clock = _Age(it.guard.age(now)), it.clock
    x.u, x.u_scale, x.mode, x.lifted, x.table, x.w_d = sup.u, sup.u_scale, sup.mode, sup.lifted, d.table, d.w_d
    x.s, x.V, x.d_min, x.kappa, x.margin = d.s, d.V, d.d_min, d.kappa, d.margin
    x.ticks, x.tick_ring, x.feedback_age, x.t_wall = d.ticks, d.tick_ring, d.feedback_age, d.wall.now()
    x.sel_last_ms, x.sel_fallback, x.sel_late, x.selector = d.sel_last_ms, d.sel_fallback, d.sel_late, d.selector
    return x


def _report(pose_clock):
    """The pose clock's report (a PoseClock, or its report already taken)."""
    return pose_clock.report() if hasattr(pose_clock, "report") else pose_clock


def ring_stats(d) -> dict:
    """The timing block's percentiles (lateness, tick duration and feedback age over the rings): the costly
    part of a document, which the publisher computes at most once a second and carries in between."""
    ls = d.loop.stats()
    return {"lateness_us": {k: ls["lateness_us"][k] for k in ("p50", "p99", "max")},
            "tick_us": {k: v for k, v in d.tick_ring.stats(1e6).items() if k in ("p50", "p99", "max")},
            "feedback_age_us": {k: v for k, v in d.feedback_age.stats(1e6).items() if k in ("p50", "p99", "max")}}


def telemetry_doc(d, now: float, seq: int, rings: dict | None = None) -> dict:
    """`rings`: ring_stats(d) computed earlier (None: now)."""
    r = d.reading
    n, n_w = d.n, d.n_w
    nan_n, nan_w = np.full(n, np.nan), np.full(n_w, np.nan)
    rings = rings if rings is not None else ring_stats(d)
    loop = d.loop
    t = now - d.t_open
    return {
        "v": pl.PAYLOAD_VERSION, "seq": seq, "t": f(t), "t_wall": f(d.t_wall),
        "t_ctrl": f(now - d.t_start) if d.t_start is not None and d.state == RUNNING else None,
        "state": d.state,
        "w": fl(d.w) if d.w is not None else None, "w_d": fl(d.w_d),
        "phi": fl(r.phi if r else nan_n), "phi_dot": fl(r.phi_dot if r else nan_n),
        "rho_dot": fl(r.rho_dot if r else nan_w),
        "u": fl(d.u), "u_scale": f(d.u_scale),
        "mode": int(d.mode), "mode_label": d.table.label(d.mode),
        "lifted": [bool(x) for x in d.lifted], "pitch": list(r.pitch) if r else ["unknown"] * n,
        "s": f(d.s), "V": f(d.V), "d_min": f(d.d_min), "kappa": f(d.kappa),
        "margin": f(d.margin),
        "obstacles": [[f(x), f(y)] for x, y in d.obstacles],
        "obstacle_vel": [[f(x), f(y)] for x, y in d.obstacle_vel],
        "faults": list(d.faults), "stop_reason": d.stop_reason,
        "pose_age_s": f(d.pose_guard.age(now)), "pose_seq": d.pose_seq, "pose_clock": _report(d.pose_clock),
        "timing": {"ticks": d.ticks, "overruns": loop.overruns, "skipped": loop.skipped, **rings},
        "selection": {"last_ms": f(d.sel_last_ms), "fallback": bool(d.sel_fallback), "late": d.sel_late,
                      "worker": d.selector.worker},
    }


PLAN_AHEAD_S = 30.0  # the desired head path published ahead of the controller time [s]
PLAN_STEP_S = 0.2  # its sampling step [s]
PLAN_EVERY_S = 5.0  # how often it is published again while RUNNING [s]


def plan_detail(trajectory, tc: float, horizon_s: float = PLAN_AHEAD_S, step_s: float = PLAN_STEP_S) -> dict:
    """The desired head path ahead, from controller time `tc`: {"t_ctrl", "step_s", "points": [[t, x, y], ...]}
    (w_d(t) of the trajectory sampled every step_s for horizon_s, or up to the end of a finite path)."""
    end = tc + horizon_s
    dur = getattr(trajectory, "duration", None)
    if isinstance(dur, float):
        end = min(end, float(getattr(trajectory, "t0", 0.0)) + dur)
    k = max(1, int(math.ceil((end - tc) / step_s)))
    pts = []
    for i in range(k + 1):
        t = min(tc + i * step_s, end) if end > tc else tc
        w_d, _ = trajectory(t)
        pts.append([round(t, 3), f(w_d[0]), f(w_d[1])])
    return {"t_ctrl": f(tc), "step_s": step_s, "points": pts}
