"""The metrics of a HIL run (`amr-hil run --json`): from the recorded series (the plant's truth beside the
daemon's telemetry), the daemon's own stats, the nodes, the plant and the mocap."""
from __future__ import annotations

import math

import numpy as np

from amrd.sim import metrics as shared
from amrd.control.trajectory import from_spec
from amrd.runtime import tail

from hil.results.attribution import by_cause, run_trips
from hil.results.slip import split_slip, transition_mask

# metrics that must be identical between two lock-step runs with the same seed (wall-clock figures excluded)
DETERMINISTIC_KEYS = (
    "collisions", "collision_episodes", "contacts_physical", "d_min_m", "avoidance_clearance_min_m",
    "clearance_min_m", "head_error_rms_m", "head_error_max_m", "stability_violations", "stability_margin_min_m",
    "jump_at_switch_phi_dot", "jump_at_switch_rho_dot", "max_jump_phi_dot", "max_jump_rho_dot", "mode_switches",
    "ticks", "running_ticks", "final_state", "slip", "slip_transition", "slip_steady", "frames",
    "tip_events", "stability_margin_plant_min_m",
)


def padded_obstacles(obstacles: list) -> np.ndarray:
    """The per-tick obstacle positions (a list of (k_t, 2)) as (T, k, 2), NaN where an obstacle is absent."""
    k = max((o.shape[0] for o in obstacles), default=0)
    ob = np.full((len(obstacles), k, 2), np.nan)
    for i, o in enumerate(obstacles):
        ob[i, : o.shape[0]] = o
    return ob


def true_clearance(run) -> tuple[np.ndarray, np.ndarray]:
    """(t (T,), clearance (T,)): the footprint clearance of the plant's true state (amrd.sim.metrics.clearance)."""
    r = run.series
    if not len(r.get("t", ())):
        return np.zeros(0), np.zeros(0)
    return np.asarray(r["t"]), shared.clearance(run.build, r["w_true"], r["phi_true"], padded_obstacles(r["obstacles"]),
                                                run.rig.plant.obstacle_radii())


def plant_stability(plant) -> dict:
    """What the plant reports of its own support: `tip_events` [{t, grounded, margin_m}] (the CoG left the
    support polygon) and `stability_margin_plant_min_m`, the least CoG margin its physics found; [] and
    None for a plant without a support model of its own."""
    events = getattr(plant, "tip_events", None)
    margin = getattr(plant, "stability_margin_plant_min_m", None)
    return {"tip_events": [dict(e) for e in events] if events else [],
            "stability_margin_plant_min_m": None if margin is None else float(margin)}


def compare_verdict(doc: dict) -> dict:
    """The verdict of a --compare run: both controllers collision-free, each clearer of the obstacle than the
    grounded baseline after t_2 (avoidance_gain_m > 0), and the smooth controller's joint-rate jump at the
    switching ticks below the previous controller's. {pass, why}."""
    sm, pr = doc["smooth"], doc["previous"]
    why = []
    for c, mm in (("smooth", sm), ("previous", pr)):
        if mm.get("collisions"):
            why.append(f"{c} collides ({mm['collisions']} ticks)")
        g = mm.get("avoidance_gain_m")
        if g is not None and not g > 0:
            why.append(f"{c} no clearer than grounded (avoidance_gain_m {g:.3f} m)")
    r = doc["jump_ratio"].get("jump_at_switch_phi_dot")
    if r is not None and not r > 1:
        why.append(f"smooth's phi_dot jump at the switches not below previous's (ratio {r:.2f})")
    if why:
        return {"pass": False, "why": "; ".join(why)}
    gains = ", ".join(f"{c} {1e3 * mm['avoidance_gain_m']:+.0f} mm" for c, mm in (("smooth", sm), ("previous", pr))
                      if mm.get("avoidance_gain_m") is not None)
    jump = f"{r:.0f}x smaller jumps in phi_dot at the switches" if r is not None else "no switch in the smooth run"
    return {"pass": True, "why": f"no collision, clearance over grounded after t_2: {gains}; smooth: {jump}"}


def run_metrics(run, wall: float) -> dict:
    """`run`: a finished `hil.run.runner.HilRun` (its rig, recorder, drive and soak); `wall`: its wall seconds."""
    rig, drive, soak = run.rig, run.drive, run.soak
    d = rig.daemon
    st = d.stats
    b = run.build
    m: dict = {"scenario": run.sc.name, "build": b.name, "controller": b.controller, "clock": run.o.clock,
               "bus": run.o.bus, "can_protocol": 2 if b.can.fd else 1, "seed": run.seed,
               "duration_s": run.duration}
    summary = run.recorder.summary
    if len(run.series["t"]):
        m.update(_series_figures(run))
    elif summary:
        m.update(_summary_figures(summary, soak))
    m.update(plant_stability(rig.plant))
    m["contacts_physical"] = int(rig.plant.contacts)
    m.update(rig.plant.support_summary())  # tip_events, stability_margin_plant_min_m (`hil.world.plant`)
    m["mode_switches"] = int(st.get("counters", {}).get("mode_switches", m.get("mode_switches_seen", 0)))
    m.update(_loop_figures(st))
    if run.o.clock == "realtime":
        m.update(_realtime_figures(run, st))
        m["nodes_behind"] = nodes_behind(m, run.dt)
    # every trip out of RUNNING with its cause: host_stall when a witness saw the host stall in its window
    m["trips"], m["stall_witnesses"] = run_trips(drive, b)
    m["trips_by_cause"] = by_cause(m["trips"])
    m["loop_stall_max_ms"] = float(st.get("loop_stall_max_ms", 0.0))
    m.update(_daemon_outcome(d, st))
    m.update(_rig_figures(rig))
    m["events"] = event_counts(d)
    m["mocap"] = {"sampled": rig.mocap.sampled, "published": rig.mocap.published, "dropped": rig.mocap.dropped}
    m["ack_timeouts"] = drive.ack_timeouts
    m["wall_s"] = wall
    m["realtime_factor"] = (run.duration / wall) if wall > 0 else 0.0
    m["replies"] = dict(drive.replies)
    m["start_refusals"] = list(drive.start_refusals)  # real time: starts refused before one held
    if soak is not None:
        m.update(_soak_figures(soak, d, st, drive))
    return m


def _series_figures(run) -> dict:
    """The figures of the recorded series (the plant's true state, the commanded u), over the RUNNING ticks:
    the shared ones (amrd.sim.metrics), head error, stability, rates, modes, slip by transition windows."""
    rig, b, r = run.rig, run.build, run.series
    n = b.n
    running = np.array([s == "RUNNING" for s in r["state"]], dtype=bool)
    T = len(r["t"])
    t = r["t"]
    ref = from_spec(run.sc.reference, run.drive.w_start)  # the HIL's own w_d, from the plant's start pose
    wd = np.array([ref(float(x))[0] for x in t])
    err = np.hypot(*(r["w_true"][:, :2] - wd[:, :2]).T)
    e_run = err[running] if running.any() else err
    # the shared figures (amrd.sim.metrics) from the plant's true state; the jumps from the commanded u
    m = dict(shared.run_metrics(b, t, r["w_true"], r["phi_true"], r["u"], r["mode"],
                                padded_obstacles(r["obstacles"]), rig.plant.obstacle_radii(), valid=running))
    m["head_error_rms_m"] = float(np.sqrt(np.mean(e_run ** 2)))
    m["head_error_max_m"] = float(e_run.max())
    marg = r["margin"][running] if running.any() else r["margin"]
    m["stability_violations"] = int(np.count_nonzero(marg <= 0.0))
    m["stability_margin_min_m"] = float(marg.min()) if marg.size else math.inf
    u = r["u"]
    m["max_abs_phi_dot"] = float(np.abs(u[running, :n]).max()) if running.any() else 0.0
    modes = np.asarray(r["mode"])
    m["mode_switches_seen"] = int(np.count_nonzero(np.diff(modes) != 0)) if T > 1 else 0
    m["running_ticks"] = int(running.sum())
    m["lifted_axes_max"] = int(r["lifted_true"].sum(axis=1).max())
    win = transition_mask(t, r["lifted"], r["in_transition"], rig.plant.pitch_transition_s)
    every = max(run.dt, float(getattr(run.recorder, "every_s", 0.0)))  # the time a sample stands for [s]
    sp = split_slip(r["slip_lat"], r["slip_travel"], r["slip_vmax"], win, every)
    m["slip_transition"], m["slip_steady"] = sp["transition"], sp["steady"]
    return m


def _summary_figures(s: dict, soak) -> dict:
    """The recorder's running summary, for a run that kept no series (a soak)."""
    return dict(collisions=s["collision_ticks"], collision_episodes=s["collisions"],
                collisions_not_running=s.get("collisions_not_running", 0),
                recoveries=list(soak.recoveries) if soak is not None else [],
                clearance_min_m=s["clearance_min"], stability_violations=s["violations"],
                stability_margin_min_m=s["margin_min"], head_error_max_m=s["err_max"])


def _loop_figures(st: dict) -> dict:
    """The daemon's loop: ticks, overruns, lateness, the tick's time, pose to CAN."""
    return {"ticks": int(st["ticks"]), "overruns": int(st["overruns"]), "skipped": int(st.get("skipped", 0)),
            "lateness_us": {k: float(st["lateness_us"].get(k, 0.0)) for k in ("p50", "p99", "max")},
            "tick_us": {k: float(st["tick_us"].get(k, 0.0)) for k in ("p50", "p99", "max")},
            "pose_to_can_us": {k: float(st["pose_to_can_us"].get(k, 0.0)) for k in ("p50", "p99")}}


def _realtime_figures(run, st: dict) -> dict:
    """A real-time run's own figures: the nodes' placement, the tick split, the servo timing, the phase
    lock and cyclictest beside the loop."""
    drive = run.drive
    m = {"nodes": run.o.nodes, "tick_split_us": st["tick_split_us"]}  # read / supervise / write / publish
    m["missed"] = st["missed"]  # every missed period: late wake-up or long tick (amrd.runtime.tail)
    # the nodes' lag spans go to the trips' witnesses (stall_witnesses.nodes), not in the figures
    m.update({k: v for k, v in (getattr(drive, "servo_timing", None) or {}).items() if k != "lag_intervals"})
    pl = run.rig.daemon.loop.stats().get("phase_lock")
    if pl is not None:
        m["phase_lock"] = pl
    ct, res = drive.cyclictest, drive.cyclictest_result
    if res:
        m["cyclictest_us"] = {k: res[k] for k in ("p50", "p99", "max")}
        m["cyclictest"] = res
    if ct is not None and ct.wakes is not None:  # each late wake-up: did cyclictest wake late then too?
        m["missed"] = tail.with_host(st["missed"], *ct.wakes, run.rig.daemon.period)
    elif ct is not None and ct.error:
        m["cyclictest_error"] = ct.error
    return m


#: a Sync older than this many periods when the nodes acted on it (p99): the nodes' process fell behind
NODES_BEHIND_PERIODS = 10


def nodes_behind(m: dict, period_s: float) -> str | None:
    """What a real-time run's `sync_age_us` says of its nodes' process, when it fell behind its Syncs (their p99 age
    above NODES_BEHIND_PERIODS periods): one line; None when it kept up or the run has no such figure. The daemon's
    Sync ledger takes a late Feedback as the answer of every Sync before it, so no fault names this."""
    age = m.get("sync_age_us") or {}
    p99 = float(age.get("p99", 0.0)) * 1e-6
    if not age.get("n") or p99 <= NODES_BEHIND_PERIODS * period_s:
        return None
    cpu = m.get("nodes_cpu_pct")
    at = f" at {cpu:.0f} % of a core" if isinstance(cpu, (int, float)) else ""
    return (f"the nodes' process fell behind its Syncs{at}: a Sync waited {1e3 * p99:.0f} ms (p99; max "
            f"{1e-3 * float(age.get('max', 0.0)):.0f} ms) before its nodes acted on it, period {1e3 * period_s:g} ms: "
            f"the robot ran on commands that old")


def _daemon_outcome(d, st: dict) -> dict:
    """Where the daemon ended: its state, faults and reasons, its and the CAN link's counters."""
    return {"final_state": d.state, "daemon_faults": list(d.faults), "stop_reason": d.stop_reason,
            "fault_reason": d.fault_reason,
            "daemon_counters": {k: v for k, v in sorted(st.get("counters", {}).items())},
            "can_counters": dict(d.reading.counters) if d.reading is not None else {}}


def _rig_figures(rig) -> dict:
    """The virtual nodes' frames and states, the plant's slip, the faults injected."""
    c = rig.nodes.counters
    return {"frames": {"nodes_rx": c.rx, "nodes_tx": c.tx, "rx_dropped": c.rx_dropped, "tx_dropped": c.tx_dropped,
                       "syncs": c.syncs, "error_frames_sent": c.error_frames_sent,
                       "command_gaps": int(sum(nd.stats.gaps for nd in rig.nodes.nodes)),
                       "node_timeouts": int(sum(nd.stats.timeouts for nd in rig.nodes.nodes))},
            "node_states": [s.name for s in rig.nodes.states()],
            "slip": {k: float(v) for k, v in rig.plant.slip_summary().items()},
            "faults_injected": [list(x) for x in rig.faults.log]}


def _soak_figures(soak, d, st: dict, drive) -> dict:
    """A soak's memory per process (and the memory trace when asked) and its telemetry subscriber's count
    (drained and closed here)."""
    m = {"rss": {"every_s": float(soak.rss_every_s), "warmup_s": soak.warmup_s, "processes": soak.rss_figures()}}
    if "daemon" in m["rss"]["processes"]:
        m["rss_kb"] = m["rss"]["processes"]["daemon"]  # this process's (the daemon's), as before
    traces = {}
    if soak.memtrace is not None:
        traces["daemon"] = soak.memtrace.report()
    if getattr(drive, "memtrace_nodes", None) is not None:
        traces["nodes"] = drive.memtrace_nodes  # the nodes' process's own
    if traces:
        m["memtrace"] = traces
    if soak.telemetry is not None:
        soak.telemetry.drain()
        soak.telemetry.close()
        c, nc = st.get("counters", {}), d.net.counters()
        m["telemetry"] = {**soak.telemetry.summary((d.last_telemetry or {}).get("seq")),
                          "coalesced": int(c.get("telemetry_coalesced", 0)),
                          "publish_errors": int(c.get("telemetry_errors", 0)) + int(nc.get("publish_errors", 0)),
                          "queue_dropped": int(nc.get("publish_dropped", 0))}
    return m


def event_counts(d) -> dict:
    """How many events of each kind the daemon has published."""
    out: dict = {}
    for e in list(getattr(d, "events", [])):
        k = e.get("kind", "?")
        out[k] = out.get(k, 0) + 1
    return out
