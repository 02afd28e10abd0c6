"""Lift sequencing measured on the plant: the kinematic controller drives the pymunk plant directly (as
`hil/run/direct.py`, no daemon, no wire) and the pitch commands around each switching time t_k come from an
`amrd.control.lift_sequence` policy.

The loop mimics the daemon's timing: the selection for t_{k+1} is computed at t_{k+1} - lead
(realtime.selection_lead_s) from the state extrapolated to t_{k+1}; at t_{k+1} the controller switches its
rows; the policy turns (mode in force, selected mode, t, t_{k+1}, T_p) into lift requests every tick. Every
policy sees the same selection timing, so the runs differ only by when the pitch servos are told to move.
Rate limits as the daemon (the whole input scaled); no stability guard (the true margin is reported).

  python -m hil.studies.lift_experiment [--scenario paper] [--duration S] [--json]

prints, for both controllers and every policy, the lateral slip in and out of the transition windows
(`hil.results.slip`), the true stability margin, the obstacle distances and the head error.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from amrd.sim import metrics as shared
from amrd.control.lift_sequence import POLICIES, pitch_commands
from amrd.control.selection import Prediction, select_mode
from amrd.control.step import control_step
from amrd.control.trajectory import paper_trajectory
from amrd.model.modes import mode_table
from amrd.control.supervisor import rate_limit_scale

from amrd.build.schema import ConfigError

from hil.world.plant import Plant
from amrd.jsonsafe import json_safe
from hil.run.scenario import Scenario, load_scenario
from hil.results.slip import split_slip, transition_mask


def drive_sequenced(build, plant: Plant, trajectory, duration: float, controller: str, policy: str = "at_switch",
                    lead_s: float | None = None, pitch_lead_s: float | None = None) -> dict:
    """Closed loop for `duration` s with the pitch commands of `policy`; returns the time series.

    lead_s: the selection lead (default realtime.selection_lead_s); pitch_lead_s: overrides the transition
    time handed to the policy (its lead is a fraction of it, see `lift_sequence.lead_time`)."""
    table = mode_table(build)
    dt = 1.0 / build.rate_hz
    dT = build.dT
    lead = float(build.realtime.selection_lead_s if lead_s is None else lead_s)
    T_p = plant.pitch_transition_s if pitch_lead_s is None else float(pitch_lead_s)
    n = build.n
    per = max(1, int(round(dT / dt)))
    lead_ticks = max(1, int(round(lead / dt)))
    steps = int(round(duration / dt))
    names = ("t", "u", "cmd", "mode", "w_true", "phi_true", "obstacles", "margin", "err", "slip_lat",
             "slip_travel", "slip_vmax", "in_transition")
    rec: dict = {k: [] for k in names}
    mode, nxt = 0, None
    w_dot = np.zeros(3)
    u = np.zeros(build.m)
    plant.take_slip_sample()
    for i in range(steps):
        t = i * dt
        w, phi = plant.w(), plant.phi()
        obs, ov = plant.obstacle_positions(), plant.obstacle_velocities()
        k, j = divmod(i, per)
        if j == 0:  # t_k: the rows switch to the selected mode (the first period selects at t_0 itself)
            if nxt is None:
                nxt = select_mode(build, table, Prediction(t, w, phi, trajectory, obs, ov),
                                  current=table.lifted[mode], controller=controller).index
            mode, nxt = nxt, None
        t_k, t_next = k * dT, (k + 1) * dT
        if j == per - lead_ticks:  # submit the selection for t_{k+1} from the state extrapolated to it
            h = t_next - t
            pred = Prediction(t_next, w + h * w_dot, phi + h * u[:n], trajectory, obs + h * ov, ov)
            nxt = select_mode(build, table, pred, current=table.lifted[mode], controller=controller).index
        w_d, wd_dot = trajectory(t)
        r = control_step(build, controller, t, t_k, w, phi, table.rows[mode], w_d, wd_dot, obs)
        scale = rate_limit_scale(np.asarray(r.u, dtype=float), n, build.joint_rate_max, build.wheel_rate_max)
        u = np.asarray(r.u, dtype=float) * scale
        w_dot = np.asarray(r.w_dot, dtype=float) * scale
        cmd = pitch_commands(table.lifted[mode], None if nxt is None else table.lifted[nxt], t, t_next, T_p, policy)
        for a in range(n):
            plant.set_yaw_rate(a, u[a])
            plant.set_lift(a, bool(cmd[a]))
        for q in range(build.n_w):
            plant.set_wheel_rate(q, u[n + q])
        plant.step(dt)
        tr = plant.truth()
        sl = plant.take_slip_sample()
        wd_next = trajectory(t + dt)[0]
        for key, v in (("t", t + dt), ("u", u), ("cmd", cmd), ("mode", mode), ("w_true", tr.w),
                       ("phi_true", tr.phi), ("obstacles", tr.obstacles.copy()), ("margin", tr.margin),
                       ("err", math.hypot(tr.w[0] - wd_next[0], tr.w[1] - wd_next[1])),
                       ("slip_lat", sl["lateral_m"]), ("slip_travel", sl["travel_m"]),
                       ("slip_vmax", sl["lat_speed_max"]), ("in_transition", sl["transition"])):
            rec[key].append(v)
    out = {k: np.asarray(v) for k, v in rec.items()}
    out["radii"] = plant.obstacle_radii()
    return out


def summarize(build, series: dict, transition_s: float) -> dict:
    """The figures of one run: slip split, stability margin, obstacle distances, head error, input jumps."""
    r = series
    dt = 1.0 / build.rate_hz
    win = transition_mask(r["t"], r["cmd"], r["in_transition"], transition_s)
    sp = split_slip(r["slip_lat"], r["slip_travel"], r["slip_vmax"], win, dt)
    figs = shared.run_metrics(build, r["t"], r["w_true"], r["phi_true"], r["u"], r["mode"], r["obstacles"], r["radii"])
    a, b = sp["transition"], sp["steady"]
    travel = a["wheel_travel_m"] + b["wheel_travel_m"]
    return {
        "slip_transition": a, "slip_steady": b,
        "lateral_slip_ratio": (a["lateral_m"] + b["lateral_m"]) / travel if travel > 0 else 0.0,
        "stability_margin_min_m": float(r["margin"].min()),
        "stability_margin_min_transition_m": float(r["margin"][win].min()) if win.any() else math.inf,
        "stability_violations": int(np.count_nonzero(r["margin"] <= 0.0)),
        **{k: figs[k] for k in ("collisions", "clearance_min_m", "d_min_m", "avoidance_clearance_min_m",
                                "jump_at_switch_phi_dot", "max_jump_phi_dot")},
        "head_error_rms_m": float(np.sqrt(np.mean(r["err"] ** 2))), "head_error_max_m": float(r["err"].max()),
        "mode_switches": int(np.count_nonzero(np.diff(r["mode"]))),
    }


def _trajectory(sc: Scenario):
    if sc.trajectory.get("type") != "paper":
        raise ValueError(f"scenario {sc.name!r} has trajectory {sc.trajectory!r}; this experiment supports "
                         "only {'type': 'paper'} (choose --scenario paper or two-obstacles)")
    return paper_trajectory()


def experiment(scenario: str = "paper", duration: float | None = None, controllers=("smooth", "previous"),
               policies=POLICIES, plant_params=None) -> dict:
    """{controller: {policy: summary}} on the scenario's plant (or `plant_params`), build and initial state."""
    sc = load_scenario(scenario)
    traj = _trajectory(sc)
    dur = float(duration if duration is not None else sc.duration_s)
    out: dict = {}
    for c in controllers:
        for p in policies:
            plant = Plant(sc.build, plant_params or sc.plant, w0=sc.w0, phi0=sc.phi0, obstacles=sc.obstacles)
            s = drive_sequenced(sc.build, plant, traj, dur, c, p)
            out.setdefault(c, {})[p] = summarize(sc.build, s, plant.pitch_transition_s)
    return out


def _table(res: dict) -> str:
    head = ("controller", "policy", "lateral slip % whole run", "in / out of transitions",
            "max lateral slip mm/s in / out", "margin min mm (violations)", "avoidance clearance mm", "head error rms / max mm",
            "jump phi_dot at switches")
    lines = [" | ".join(head), " | ".join("---" for _ in head)]
    for c, byp in res.items():
        for p, m in byp.items():
            a, b = m["slip_transition"], m["slip_steady"]
            lines.append(" | ".join((
                c, p, f"{100 * m['lateral_slip_ratio']:.2f}",
                f"{100 * a['lateral_slip_ratio']:.2f} / {100 * b['lateral_slip_ratio']:.2f}",
                f"{1e3 * a['lateral_slip_speed_max']:.1f} / {1e3 * b['lateral_slip_speed_max']:.1f}",
                f"{1e3 * m['stability_margin_min_m']:.1f} ({m['stability_violations']})",
                f"{1e3 * m['avoidance_clearance_min_m']:.1f}",
                f"{1e3 * m['head_error_rms_m']:.2f} / {1e3 * m['head_error_max_m']:.2f}",
                f"{m['jump_at_switch_phi_dot']:.3f}")))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.studies.lift_experiment", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--policy", action="append", choices=POLICIES, help="repeatable (default: all)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        res = experiment(a.scenario, a.duration, policies=tuple(a.policy) if a.policy else POLICIES)
    except (ConfigError, ValueError) as e:
        print(f"lift_experiment: {e}", file=sys.stderr)
        return 2
    print(json.dumps(json_safe(res)) if a.json else _table(res))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
