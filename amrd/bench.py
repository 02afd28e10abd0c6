"""`amrd bench [--json] [--quick] [--skip-loop]`: performance figures and ratios (issue 6, docs/performance.md).

One-core figures: the bench re-executes itself with OMP/OPENBLAS/MKL threads = 1 and pins itself to
one CPU for the compute parts. Every figure is a median over repeated runs; the machine is a noisy
VM, so judge the ratios measured in one run. Every loop is bounded.
"""
from __future__ import annotations

import copy
import gc
import json
import os
import re
import signal
import subprocess
import sys
import time

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

TARGETS = {
    "select_full_ms": 50.0,
    "select_agreement": 0.95,
    "tick_p99_us_n8": 150.0,
    "tick_ratio_n16_n8": 2.5,
    "daemon_tick_p50_us": 500.0,
    "beam_ms": 100.0,
    "beam_gap": 0.02,
    "loop_vs_cyclictest_p99": 1.5,
    "loop_selection_p99_change": 0.10,
}


def _reexec_single_thread(args) -> int | None:
    if all(os.environ.get(v) == "1" for v in _THREAD_VARS):
        return None
    env = dict(os.environ, **{v: "1" for v in _THREAD_VARS})
    argv = [sys.executable, "-m", "amrd.cli", "bench"]
    argv += ["--json"] if args.json else []
    argv += ["--quick"] if args.quick else []
    argv += ["--skip-loop"] if args.skip_loop else []
    return subprocess.call(argv, env=env)


def scaled_build(n: int):
    """paper-n8's document with n axes, one active wheel per axis on alternating sides (l_w = +-0.052)."""
    from .config import load_build, parse_build

    d = copy.deepcopy(load_build("paper-n8").raw)
    d["name"] = f"paper-n{n}"
    d["geometry"]["n"] = n
    d["geometry"]["active_wheels"] = [{"axis": i + 1, "l_w": 0.052 * (-1) ** i} for i in range(n)]
    d["can"]["node_ids"] = None
    d["modes"]["reduced"] = None
    return parse_build(d)


def _pct(x, q):
    import numpy as np

    return float(np.percentile(np.asarray(x, dtype=float), q))


def _med(x):
    import numpy as np

    return float(np.median(np.asarray(x, dtype=float)))


def recorded_states(build, controllers=("smooth", "previous"), duration=25.0, modes="full"):
    """The fixed set of recorded selection inputs: the paper scenario (amrd.sim, deterministic), one state
    per switching time, for each controller. -> list of (controller, Prediction, current lifted)."""
    from .sim import simulate

    out = []
    for c in controllers:
        rec = []
        simulate(build, controller=c, modes=modes, duration=duration, record=rec)
        out += [(c, p, cur) for p, cur in rec]
    return out


# ----------------------------------------------------------------------------------------- tick

def bench_tick(quick: bool) -> dict:
    """One control update: A, B, the smooth input with its projection (kappa != 0), w_dot, and the guards
    (singularity and stability margin of the current mode), via control_step(..., margin=True)."""
    import numpy as np

    from .config import load_build
    from .control.step import control_step
    from .control.trajectory import paper_trajectory
    from .model.modes import mode_table

    reps, per = (3, 300) if quick else (7, 2000)
    res = {}
    builds = {4: scaled_build(4), 8: load_build("paper-n8"), 12: scaled_build(12), 16: scaled_build(16)}
    samples = {n: [] for n in builds}
    setups = {}
    for n, b in builds.items():
        t = mode_table(b, "reduced")
        rows = t.rows[min(3, len(t) - 1)]  # two adjacent axes lifted
        phi = 0.25 * np.sin(np.arange(n) * 0.9)
        w = np.array([0.05, 0.0, np.pi])
        wd, wdd = paper_trajectory()(5.3)
        setups[n] = (b, w, phi, rows, wd, wdd, np.array([[-0.3, -0.047]]))
    for _ in range(reps):  # interleave the builds so that the ratios see the same machine state
        for n, (b, w, phi, rows, wd, wdd, obs) in setups.items():
            ts = np.empty(per)
            pc = time.perf_counter_ns
            for i in range(per):
                t0 = pc()
                control_step(b, "smooth", 5.3, 5.0, w, phi, rows, wd, wdd, obs, margin=True)
                ts[i] = pc() - t0
            samples[n].append((np.percentile(ts, 50) / 1e3, np.percentile(ts, 99) / 1e3))
    for n in builds:
        res[f"n{n}"] = {"p50": _med([s[0] for s in samples[n]]), "p99": _med([s[1] for s in samples[n]])}
    res["ratio_n16_n8"] = {"p50": res["n16"]["p50"] / res["n8"]["p50"], "p99": res["n16"]["p99"] / res["n8"]["p99"]}
    return res


def daemon_tick_rig(hz: float = 500.0, ticks: int = 3000, channel: str | None = None):
    """The daemon's whole tick (CAN read + decode, guards, control_step, CAN write, telemetry) in lock-step
    against the protocol's reference nodes (`benchsupport.StandInPlant`) on a python-can virtual bus:
    paper-n8, full table, paper trajectory with the paper's obstacle, RUNNING, inline selector (the ticks that ran a selection
    inline are left out; the daemon runs it in a worker). In-process pose (NullNet), SteppedClock.
    Returns the per-tick wall times [s] (np.ndarray) and the daemon."""
    import numpy as np
    import can

    from .benchsupport import StandInPlant
    from .config import load_build
    from .runtime.clock import SteppedClock
    from .runtime.daemon import Daemon
    from .runtime.ports import NullNet

    ch = channel or f"bench-tick-{os.getpid()}"
    b = load_build("paper-n8").with_changes(
        control={"rate_hz": float(hz)}, modes={"table": "full"}, can={"interface": "virtual", "channel": ch},
        realtime={"selection_worker": "inline", "freeze_gc": False})
    dbus = can.Bus(interface="virtual", channel=ch)
    pbus = can.Bus(interface="virtual", channel=ch)
    plant = StandInPlant(b, pbus)
    clock = SteppedClock(100.0)
    net = NullNet()
    d = Daemon(b, clock=clock, can_bus=dbus, net_port=net)
    times = []
    try:
        d.open()
        plant.heartbeats()
        seq = [0]

        def step():
            seq[0] += 1
            net.put_pose({"seq": seq[0], "stamp": time.time(), "w": [float(x) for x in plant.w]})
            if seq[0] % 5 == 0:  # the paper's obstacle at 100 Hz (as the loop bench's plant publishes it)
                net.put_obstacles({"seq": seq[0], "stamp": time.time(),
                                   "obstacles": [{"p": [-0.3, 0.01 * (plant.t % 20.0) - 0.1]}]})
            sub = d._submitted
            t0 = time.perf_counter()
            d.tick()
            dt = time.perf_counter() - t0
            plant.pump()
            clock.advance(d.period)
            return dt, sub != d._submitted

        for _ in range(20):
            step()
        d.handle_command("trajectory", b'{"type":"paper"}')
        d.handle_command("start", b"{}")
        step()
        if d.state != "RUNNING":
            raise RuntimeError(f"rig daemon not RUNNING: {d.state} {d.stop_reason or d.fault_reason}")
        gc.collect()
        for _ in range(int(ticks)):
            dt, selected = step()
            if d.state != "RUNNING":
                break
            if not selected:
                times.append(dt)
    finally:
        d.close()
        pbus.shutdown()
        dbus.shutdown()
    return np.asarray(times), d


def bench_daemon_tick(quick: bool) -> dict:
    """`daemon_tick_us` {p50, p99}: the daemon's whole tick with I/O on the virtual bus (see daemon_tick_rig)."""
    reps, ticks = (2, 800) if quick else (5, 2500)
    p50, p99, n, modes = [], [], 0, set()
    for r in range(reps):
        ts, d = daemon_tick_rig(500.0, ticks, channel=f"bench-tick-{os.getpid()}-{r}")
        p50.append(_pct(ts, 50) * 1e6)
        p99.append(_pct(ts, 99) * 1e6)
        n += len(ts)
        modes.add(d.counters["mode_switches"])
    return {"p50": _med(p50), "p99": _med(p99), "ticks": n, "rate_hz": 500.0, "mode_switches": max(modes)}


# ----------------------------------------------------------------------------------------- selection

def bench_select(quick: bool) -> dict:
    import numpy as np

    from .config import load_build
    from .control.selection import select_mode
    from .model.modes import mode_table

    b = load_build("paper-n8")
    states = recorded_states(b, duration=8.0 if quick else 25.0)
    reps = 1 if quick else 3
    out = {}
    for kind in ("reduced", "full"):
        t = mode_table(b, kind)
        ms = []
        for _ in range(reps):
            for c, p, cur in states:
                ms.append(select_mode(b, t, p, current=cur, controller=c, strategy="exhaustive").elapsed_ms)
        out[kind] = {"median": _med(ms), "p90": _pct(ms, 90), "n_modes": len(t)}
    out["ratio_full_reduced"] = out["full"]["median"] / out["reduced"]["median"]
    out["prediction_dt_s"] = b.section("selection")["prediction_dt"]
    out["integrator"] = b.section("selection")["integrator"]
    # the agreement set: >= 50 smooth states (the paper scenario run with the full and with the reduced
    # table: 25 switching times each), and the previous controller's 25 (full table), reported apart
    ag = states + recorded_states(b, controllers=("smooth",), duration=8.0 if quick else 25.0, modes="reduced")
    out["agreement"] = agreement(b, ag if not quick else ag[:: max(1, len(ag) // 12)])
    return out


REFERENCE = {"dt": 0.01, "integrator": "heun", "exact_w": False}  # the fine-step reference prediction
NEAR_TIE = 1e-3  # documented near-tie: the fast choice within 0.1 % of the reference optimum (J judged by the reference)


def agreement(b, states) -> dict:
    """select_agreement: on each recorded state, the fast selection (the build's defaults) vs a fine-step
    reference: dt = 10 ms, Heun, w integrated from the constraints' w_dot (not the closed form), the same
    constraints — stability checked at the same instants (the fast path's check instants, selection.check_dt
    or every fast step). Strict (same mode) is the judged figure; also reported: near-ties, the agreement
    against a reference that checks stability at every 10 ms step, and the regret (the fast choice's J
    on the reference prediction). Per controller; 'smooth' (the shipped default) is judged."""
    import numpy as np

    from .control.selection import select_mode
    from .model.modes import mode_table

    t = mode_table(b, "full")
    sel = b.section("selection")
    steps = max(1, int(round(b.dT / sel["prediction_dt"])))
    check = sel["check_dt"] or b.dT / steps
    per = {}
    ref_ms = []
    for c, p, cur in states:
        fast = select_mode(b, t, p, current=cur, controller=c)
        ref = select_mode(b, t, p, current=cur, controller=c, check_dt=check, **REFERENCE)
        dense = (select_mode(b, t, p, current=cur, controller=c, check_dt=REFERENCE["dt"], **REFERENCE)
                 if c == "smooth" else None)
        ref_ms.append(ref.elapsed_ms)
        Jr = ref.J[ref.index]
        rg = (ref.J[fast.index] - Jr) / abs(Jr) if np.isfinite(Jr) and Jr else 0.0
        per.setdefault(c, []).append((fast.index == ref.index, rg, dense is None or fast.index == dense.index))
    out = {"reference": dict(REFERENCE, check_dt=check), "reference_ms_median": _med(ref_ms)}
    for c, v in per.items():
        same = np.array([x[0] for x in v])
        rg = np.array([x[1] for x in v], dtype=float)
        out[c] = {"fraction": float(same.mean()), "states": len(v),
                  "near_tie_fraction": float(np.mean(same | (rg <= NEAR_TIE))),
                  "dense_check_fraction": float(np.mean([x[2] for x in v])) if c == "smooth" else None,
                  "regret_max": float(rg.max()), "regret_median": _med(rg)}
    judged = "smooth" if "smooth" in out else next(iter(per))
    out["fraction"] = out[judged]["fraction"]
    out["states"] = sum(out[c]["states"] for c in per)
    out["judged"] = judged
    return out


def bench_beam(quick: bool) -> dict:
    """Beam vs exhaustive on recorded states (paper scenario, smooth, reduced table in the run) at n = 10, 12;
    beam timing also at n = 16."""
    import numpy as np

    from .control.selection import select_mode
    from .model.modes import mode_table

    out = {}
    for n in (10, 12, 16):
        b = scaled_build(n)
        dur = 6.0 if quick else 25.0
        states = recorded_states(b, controllers=("smooth",), duration=dur, modes="reduced")
        t = mode_table(b, "full")
        gaps, ms, ms_ex, nev = [], [], [], []
        for c, p, cur in states:
            sb = select_mode(b, t, p, current=cur, controller=c, strategy="beam")
            ms.append(sb.elapsed_ms)
            nev.append(sb.n_candidates)
            if n <= 12:
                se = select_mode(b, t, p, current=cur, controller=c, strategy="exhaustive")
                ms_ex.append(se.elapsed_ms)
                gaps.append((sb.J[sb.index] - se.J[se.index]) / abs(se.J[se.index]) if not se.fallback else 0.0)
        r = {"n_modes": len(t), "states": len(states), "beam_ms_median": _med(ms), "beam_ms_max": float(max(ms)),
             "evaluated_median": _med(nev)}
        if gaps:
            r.update(gap_max=float(max(gaps)), gap_median=_med(gaps), exhaustive_ms_median=_med(ms_ex),
                     optimum_found=float(np.mean(np.asarray(gaps) <= 1e-12)))
        out[f"n{n}"] = r
    return out


# ----------------------------------------------------------------------------------------- loop

def _cyclictest(seconds: float, period_us: int, max_us: int = 20000, prio: int = 0):
    """Start cyclictest bounded by -D (SCHED_FIFO `prio` when > 0); returns the Popen (stop it by its pid)."""
    exe = "cyclictest"
    return subprocess.Popen([exe, "-q", f"-D{int(max(1, seconds))}", f"-i{period_us}", f"-h{max_us}", "-m", "-t1"]
                            + ([f"-p{prio}"] if prio else []),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _parse_histogram(text: str) -> dict:
    """cyclictest -h output: lines 'usec count' then '# Max Latencies' etc. -> p50/p99/max [us]."""
    import numpy as np

    counts = []
    for line in text.splitlines():
        if line.startswith("#"):
            m = re.match(r"# Max Latencies:\s+(\d+)", line)
            if m:
                mx = int(m.group(1))
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit():
            counts.append((int(parts[0]), int(parts[1])))
    if not counts:
        return {}
    us = np.array([c[0] for c in counts], float)
    cnt = np.array([c[1] for c in counts], float)
    cdf = np.cumsum(cnt) / max(cnt.sum(), 1)
    q = lambda f: float(us[np.searchsorted(cdf, f)])
    res = {"p50": q(0.5), "p99": q(0.99), "samples": int(cnt.sum())}
    res["max"] = float(mx) if "mx" in locals() else float(us[cnt > 0].max())
    return res


def bench_loop(quick: bool) -> dict:
    try:
        from .runtime.daemon import Daemon  # noqa: F401
    except Exception as e:  # pragma: no cover
        return {"skipped": f"daemon not available ({type(e).__name__}: {e})"}
    try:
        return _bench_loop(quick)
    except Exception as e:
        return {"skipped": f"loop bench failed: {type(e).__name__}: {e}"}


LOOP_PRIORITY = 50  # SCHED_FIFO priority of the daemon's control thread and of cyclictest


def _rig_build(hz: float, channel: str, port: int):
    """paper-n8 on the full table at `hz`, virtual CAN, zenoh loopback; control thread SCHED_FIFO on the
    first CPU, the selection worker on the other one at nice +10; timeouts widened for this VM's steal."""
    from .config import load_build

    b = load_build("paper-n8")
    cpus = sorted(os.sched_getaffinity(0))
    ctl, other = cpus[0], cpus[-1]
    return b.with_changes(
        control={"rate_hz": float(hz)}, modes={"table": "full"},
        can={"interface": "virtual", "channel": channel},
        zenoh={"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"], "connect": [], "multicast_scouting": False},
        safety={"pose_timeout_s": 0.5, "feedback_timeout_s": 0.4, "heartbeat_timeout_s": 1.5},
        realtime={"sched_fifo_priority": LOOP_PRIORITY, "cpu_affinity": [ctl], "selection_cpu": [other],
                  "selection_nice": 10, "freeze_gc": True, "selection_worker": "process"}), ctl, other


def run_daemon(hz: float, active: bool, seconds: float) -> dict:
    """The daemon RUNNING (paper trajectory, full table) against the stand-in plant in its own process
    (virtual CAN bridged by a socketpair; pose and obstacle over zenoh loopback at 100 Hz), its own
    selector worker on the full table (active) or with submissions disabled (inactive), and cyclictest
    (same SCHED_FIFO priority and period) during the measured `seconds`."""
    import threading

    from .benchsupport import PlantProcess
    from .io.zenoh_config import free_port, loopback
    from .runtime.daemon import Daemon
    import can

    port = free_port()
    ch = f"bench-{os.getpid()}-{hz}-{int(active)}"
    b, ctl, other = _rig_build(hz, ch, port)
    bus = can.Bus(interface="virtual", channel=ch)
    d = Daemon(b, can_bus=bus, zenoh_config=loopback(port, listen=True))
    plant = None
    th = None
    ct = None
    try:
        d.open()
        if not active:
            d.selector.submit = lambda *a, **k: None  # selection disabled; the worker process stays
        plant = PlantProcess(b, ch, zenoh_port=port, pose_hz=100.0, seconds=seconds + 30.0, cpu=other)
        th = threading.Thread(target=d.run, kwargs={"until": time.monotonic() + seconds + 20.0}, name="amrd-loop",
                              daemon=True)
        th.start()
        t_end = time.monotonic() + 15.0
        while d.pose_seq is None or d.reading is None or d.reading.faults:
            if time.monotonic() > t_end:
                raise RuntimeError(f"no pose/feedback from the plant (faults {d.reading.faults if d.reading else None})")
            time.sleep(0.05)
        d.handle_command("trajectory", b'{"type":"paper"}', timeout=2.0)
        rep = json.loads(d.handle_command("start", b"{}", timeout=2.0))
        if d.state != "RUNNING":
            raise RuntimeError(f"daemon not RUNNING after start: {d.state} ({rep}; {d.stop_reason or d.fault_reason})")
        time.sleep(1.2)  # past the first switching time
        d.loop.lateness.clear()
        d.tick_ring.clear()
        d.pose_to_can.clear()
        ov0, sk0, sel0, late0, tk0 = d.loop.overruns, d.loop.skipped, d.sel_count, d.sel_late, d.loop.ticks
        ct = _cyclictest(seconds, int(1e6 / hz), prio=LOOP_PRIORITY)
        time.sleep(seconds)
        st = d.stats
        state = d.state
        out = {"state": state, "ticks": d.loop.ticks - tk0, "overruns": d.loop.overruns - ov0,
               "skipped": d.loop.skipped - sk0, "selections": d.sel_count - sel0, "selection_late": d.sel_late - late0,
               "selection_last_ms": d.sel_last_ms,
               "lateness_us": {k: st["lateness_us"][k] for k in ("p50", "p99", "max")},
               "tick_us": {k: st["tick_us"][k] for k in ("p50", "p99", "max")},
               "pose_to_can_us": {k: st["pose_to_can_us"][k] for k in ("p50", "p99", "max", "n")},
               "realtime": {r["knob"]: r["detail"] if r["applied"] else f"NOT applied: {r['detail']}"
                            for r in d.realtime_report if r["requested"]},
               "control_cpu": ctl, "selection_cpu": other}
        if state != "RUNNING":
            out["stop_reason"] = d.stop_reason or d.fault_reason
    finally:
        d.request_shutdown()
        if th is not None:
            th.join(timeout=10.0)
        d.close()
        if plant is not None:
            plant.close()
        bus.shutdown()
    try:
        so, _ = ct.communicate(timeout=seconds + 10) if ct is not None else ("", "")
    except subprocess.TimeoutExpired:
        os.kill(ct.pid, signal.SIGINT)
        so, _ = ct.communicate(timeout=5)
    out["cyclictest_us"] = _parse_histogram(so)
    lat, cyc = out["lateness_us"], out["cyclictest_us"]
    out["ratio_p99_vs_cyclictest"] = lat["p99"] / cyc["p99"] if cyc.get("p99") else None
    return out


def _bench_loop(quick: bool) -> dict:
    """Loop lateness of the running daemon at 100 and 500 Hz, selection active vs disabled, beside cyclictest."""
    seconds = 4.0 if quick else 10.0
    out = {}
    for hz in (100, 500):
        for active in (False, True):
            out[f"{hz}hz_{'active' if active else 'inactive'}"] = run_daemon(hz, active, seconds)
        a, i = out[f"{hz}hz_active"]["lateness_us"]["p99"], out[f"{hz}hz_inactive"]["lateness_us"]["p99"]
        out[f"{hz}hz_selection_p99_change"] = (a - i) / i if a is not None and i else None
    return out


# ----------------------------------------------------------------------------------------- report

def _pf(ok) -> str:
    return "PASS" if ok else "FAIL"


def main(args) -> int:
    rc = _reexec_single_thread(args)
    if rc is not None:
        return rc
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if cpus:
        os.sched_setaffinity(0, {cpus[-1]})
    t0 = time.monotonic()
    doc = {"threads": 1, "cpu": cpus[-1] if cpus else None, "quick": bool(args.quick)}
    gc.collect()
    doc["tick_us"] = bench_tick(args.quick)
    doc["daemon_tick_us"] = bench_daemon_tick(args.quick)
    doc["select_ms"] = bench_select(args.quick)
    doc["beam"] = bench_beam(args.quick)
    if cpus:
        os.sched_setaffinity(0, set(cpus))
    if args.skip_loop:
        doc["loop"] = {"skipped": "--skip-loop"}
    else:
        doc["loop"] = bench_loop(args.quick)
    lp0 = doc["loop"]
    if "skipped" in lp0:
        doc["pose_to_can_us"] = {"skipped": "needs the loop runs"}
    else:  # the daemon's own figure: pose payload stamp (plant process, zenoh loopback) -> the CAN write using it
        doc["pose_to_can_us"] = {k: lp0[k]["pose_to_can_us"] for k in lp0 if isinstance(lp0[k], dict)}
    s, tk, bm = doc["select_ms"], doc["tick_us"], doc["beam"]
    checks = {
        "select_ms.full median <= 50": s["full"]["median"] <= TARGETS["select_full_ms"],
        "select_agreement >= 0.95": s["agreement"]["fraction"] >= TARGETS["select_agreement"],
        "tick_us.n8.p99 <= 150": tk["n8"]["p99"] <= TARGETS["tick_p99_us_n8"],
        "tick_us n16/n8 p99 <= 2.5": tk["ratio_n16_n8"]["p99"] <= TARGETS["tick_ratio_n16_n8"],
        "daemon_tick_us.p50 < 500": doc["daemon_tick_us"]["p50"] < TARGETS["daemon_tick_p50_us"],
        "beam median <= 100 ms (n10, n12, n16)": all(bm[k]["beam_ms_median"] <= TARGETS["beam_ms"] for k in bm),
        "beam J gap <= 2 % (n10, n12)": all(bm[k].get("gap_max", 0.0) <= TARGETS["beam_gap"] for k in bm),
    }
    lp = doc["loop"]
    if "skipped" not in lp:
        for hz in (100, 500):
            r = lp[f"{hz}hz_active"]["ratio_p99_vs_cyclictest"]
            checks[f"loop {hz} Hz p99 <= 1.5x cyclictest"] = r is not None and r <= TARGETS["loop_vs_cyclictest_p99"]
            ch = lp[f"{hz}hz_selection_p99_change"]
            checks[f"loop {hz} Hz selection moves p99 < 10 %"] = ch is not None and ch < TARGETS["loop_selection_p99_change"]
    doc["checks"] = {k: _pf(v) for k, v in checks.items()}
    doc["elapsed_s"] = time.monotonic() - t0
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"amrd bench ({'quick, ' if args.quick else ''}1 thread, pinned to cpu {doc['cpu']}; medians over repeated runs)")
    for n in (4, 8, 12, 16):
        print(f"  tick_us n{n:<2d}          p50 {tk[f'n{n}']['p50']:8.1f}   p99 {tk[f'n{n}']['p99']:8.1f}")
    print(f"  tick ratio n16/n8     p50 {tk['ratio_n16_n8']['p50']:8.2f}   p99 {tk['ratio_n16_n8']['p99']:8.2f}   (target p99 <= 2.5)")
    print(f"  tick_us n8 p99 target <= 150")
    dt = doc["daemon_tick_us"]
    print(f"  daemon_tick_us n8     p50 {dt['p50']:8.1f}   p99 {dt['p99']:8.1f}   (whole tick with CAN I/O on the virtual bus "
          f"vs the reference nodes, lock-step, {dt['ticks']} ticks, {dt['mode_switches']} mode switches; target p50 < 500)")
    print(f"  select_ms reduced     median {s['reduced']['median']:7.2f}  ({s['reduced']['n_modes']} modes)")
    print(f"  select_ms full        median {s['full']['median']:7.2f}  ({s['full']['n_modes']} modes, prediction dt "
          f"{s['prediction_dt_s']} s {s['integrator']}; target <= 50)   full/reduced {s['ratio_full_reduced']:.1f}x")
    a = s["agreement"]
    for c in ("smooth", "previous"):
        if c in a:
            r = a[c]
            print(f"  select_agreement {c:8s} {r['fraction']:.3f} on {r['states']} states vs the dt = 10 ms reference"
                  f"{' (judged, target >= 0.95)' if c == a['judged'] else ' (reported)'}; near-tie <= 0.1 %: "
                  f"{r['near_tie_fraction']:.3f}; vs stability checked every 10 ms: {r['dense_check_fraction']}; "
                  f"regret max {r['regret_max']:.2e}")
    print(f"                        reference {a['reference']} {a['reference_ms_median']:.0f} ms median")
    for k, r in bm.items():
        g = f"gap max {100 * r['gap_max']:.3f} %, optimum found {r['optimum_found']:.2f}, exhaustive {r['exhaustive_ms_median']:.0f} ms" if "gap_max" in r else "exhaustive not run"
        print(f"  beam {k:4s} {r['n_modes']:6d} modes  median {r['beam_ms_median']:6.1f} ms (max {r['beam_ms_max']:.0f}), "
              f"{r['evaluated_median']:.0f} evaluated; {g}")
    if "skipped" in lp:
        print(f"  loop: skipped ({lp['skipped']})")
    else:
        for k, r in lp.items():
            if isinstance(r, dict):
                la, cy = r["lateness_us"], r["cyclictest_us"]
                rt = r["ratio_p99_vs_cyclictest"]
                print(f"  loop {k:16s} {r['state']}: lateness p50/p99/max {la['p50']:.0f}/{la['p99']:.0f}/{la['max']:.0f} us; "
                      f"cyclictest {cy.get('p50')}/{cy.get('p99')}/{cy.get('max')} us; p99 ratio "
                      f"{rt if rt is None else round(rt, 2)} (target <= 1.5); daemon tick p50/p99 "
                      f"{r['tick_us']['p50']:.0f}/{r['tick_us']['p99']:.0f} us; overruns {r['overruns']}/{r['ticks']}; "
                      f"selections {r['selections']} (late {r['selection_late']})")
            else:
                print(f"  loop {k}: {r if r is None else f'{100 * r:+.1f} %'} (target < +10 %)")
        print(f"  loop realtime knobs: {lp['500hz_active']['realtime']}")
    pc = doc["pose_to_can_us"]
    if "skipped" in pc:
        print(f"  pose_to_can_us: skipped ({pc['skipped']})")
    else:
        for k, r in pc.items():
            print(f"  pose_to_can_us {k:16s} p50 {r['p50']:8.0f}   p99 {r['p99']:8.0f}   (n {r['n']}; zenoh loopback pose at "
                  f"100 Hz -> virtual CAN; includes the wait for the next tick)")
    for k, v in doc["checks"].items():
        print(f"  [{v}] {k}")
    print(f"  ({doc['elapsed_s']:.0f} s)")
    return 0
