"""`amrd bench [--json] [--quick] [--skip-loop]`: performance figures and ratios (issue 6, docs/performance.md).

One-core figures: the bench re-executes itself with OMP/OPENBLAS/MKL threads = 1 and pins itself to
one CPU for the compute parts. Every figure is a median over repeated runs; the machine is a noisy
VM, so judge the ratios measured in one run. Every loop is bounded.
"""
from __future__ import annotations

import copy
import gc
import json
import math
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
    argv += ["--only-loop"] if getattr(args, "only_loop", False) else []
    argv += ["--loop-pairs", str(args.loop_pairs)] if getattr(args, "loop_pairs", None) else []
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
    from .control.step import KERNEL, control_step, control_step_numpy
    from .control.trajectory import paper_trajectory
    from .model.modes import mode_table

    reps, per = (3, 300) if quick else (7, 2000)
    res = {}
    builds = {4: scaled_build(4), 8: load_build("paper-n8"), 12: scaled_build(12), 16: scaled_build(16)}
    samples = {n: [] for n in builds}
    samples["n8_numpy"] = []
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
        # the same update on the numpy path (what the kernel replaces), interleaved in the same repetitions
        b, w, phi, rows, wd, wdd, obs = setups[8]
        ts = np.empty(per)
        for i in range(per):
            t0 = pc()
            control_step_numpy(b, "smooth", 5.3, 5.0, w, phi, rows, wd, wdd, obs, margin=True)
            ts[i] = pc() - t0
        samples["n8_numpy"].append((np.percentile(ts, 50) / 1e3, np.percentile(ts, 99) / 1e3))
    for n in builds:
        res[f"n{n}"] = {"p50": _med([s[0] for s in samples[n]]), "p99": _med([s[1] for s in samples[n]])}
    res["n8_numpy"] = {"p50": _med([s[0] for s in samples["n8_numpy"]]), "p99": _med([s[1] for s in samples["n8_numpy"]])}
    res["kernel"] = KERNEL
    res["ratio_n16_n8"] = {"p50": res["n16"]["p50"] / res["n8"]["p50"], "p99": res["n16"]["p99"] / res["n8"]["p99"]}
    res["ratio_numpy_kernel_n8"] = {q: res["n8_numpy"][q] / res["n8"][q] for q in ("p50", "p99")}
    return res


_KERNEL_COST = r"""
import json, os, time
t0 = time.perf_counter()
from amrd.control import step
t1 = time.perf_counter()
rss = [l for l in open("/proc/self/status") if l.startswith("VmRSS:")][0].split()[1]
print(json.dumps({"kernel": step.KERNEL, "import_s": t1 - t0, "rss_mb": int(rss) / 1024}))
"""


def bench_kernel_cost() -> dict:
    """What the compiled kernel costs a process: import time of amrd.control.step (numba's cache warm:
    loading, not compiling) and the resident memory after it, in a fresh interpreter, numba vs numpy."""
    out = {}
    for name in ("numba", "numpy"):
        vals = []
        for _ in range(3):
            env = dict(os.environ, AMRD_KERNEL=name)
            r = subprocess.run([sys.executable, "-c", _KERNEL_COST], env=env, capture_output=True, text=True, timeout=300)
            if r.returncode != 0:
                return {"error": f"AMRD_KERNEL={name}: {r.stderr.strip().splitlines()[-1:]}"}
            vals.append(json.loads(r.stdout))
        out[name] = {"import_s": _med([v["import_s"] for v in vals]), "rss_mb": _med([v["rss_mb"] for v in vals])}
    return out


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

LOOP_PRIORITY = 50  # SCHED_FIFO priority of the daemon's control thread and of cyclictest
LOOP_PAIRS, LOOP_PAIRS_QUICK = 6, 2  # inactive/active pairs per rate (ABBA order)
LOOP_SECONDS, LOOP_SECONDS_QUICK = 5, 3  # measured seconds per run (integers: cyclictest -D)
LOAD_SECONDS, LOAD_SECONDS_QUICK, LOAD_BLOCK_S = 14, 5, 0.3  # the within-run selection-load run per rate
LOOP_SKIP_S = 1.0  # the first second of each run's window is left out (cyclictest's and the loop's)


def _cyclictest(seconds: float, period_us: int, prio: int = 0, cpu: int | None = None):
    """Start cyclictest bounded by -D (SCHED_FIFO `prio` when > 0, pinned to `cpu` when given), one
    line per wake-up (-v); returns the Popen (stop it by its pid)."""
    return subprocess.Popen(["cyclictest", "-q", "-v", f"-D{int(max(1, seconds))}", f"-i{period_us}", "-m", "-t1"]
                            + ([f"-p{prio}"] if prio else []) + ([f"-a{cpu}"] if cpu is not None else []),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _parse_verbose(text: str, period_us: int, skip_s: float = 0.0, with_index: bool = False):
    """cyclictest -v lines 'thread: cycle: latency_us' -> latencies [us] (np.ndarray) of the cycles after
    the first `skip_s` seconds (cycle index * period); with_index: (cycle indices, latencies)."""
    import numpy as np

    skip = int(round(skip_s * 1e6 / period_us))
    lat, idx = [], []
    for line in text.splitlines():
        parts = line.replace(":", " ").split()
        if len(parts) == 3 and all(p.isdigit() for p in parts) and int(parts[1]) >= skip:
            lat.append(int(parts[2]))
            idx.append(int(parts[1]))
    if with_index:
        return np.asarray(idx, dtype=float), np.asarray(lat, dtype=float)
    return np.asarray(lat, dtype=float)


def _on_off(lat_us, t, blocks) -> dict:
    """Lateness of the wake-ups in the loaded blocks ("on") and in the idle ones ("off") of one run;
    p99_change = p99 on / p99 off - 1."""
    import numpy as np

    on = np.zeros(len(t), dtype=bool)
    off = np.zeros(len(t), dtype=bool)
    for a, e, busy in blocks:
        m = (t >= a) & (t < e)
        if busy:
            on |= m
        else:
            off |= m
    res = {"on": _lat_stats(lat_us[on]), "off": _lat_stats(lat_us[off])}
    p_on, p_off = res["on"]["p99"], res["off"]["p99"]
    res["p99_change"] = p_on / p_off - 1.0 if p_on is not None and p_off else None
    return res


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


def _lat_stats(us) -> dict:
    if len(us) == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": _pct(us, 50), "p99": _pct(us, 99), "max": float(max(us)), "n": int(len(us))}


def bench_loop(quick: bool, pairs: int | None = None) -> dict:
    try:
        from .runtime.daemon import Daemon  # noqa: F401
    except Exception as e:  # pragma: no cover
        return {"skipped": f"daemon not available ({type(e).__name__}: {e})"}
    try:
        return _bench_loop(quick, pairs)
    except Exception as e:
        return {"skipped": f"loop bench failed: {type(e).__name__}: {e}"}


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


def _placement(d, control_tid: int | None, ctl: int, other: int) -> dict:
    """What the kernel reports for the control thread and every thread of the selection worker process,
    and whether that is what the build asks for (control: SCHED_FIFO LOOP_PRIORITY on `ctl` only; worker:
    SCHED_OTHER, nice 10, on `other` only)."""
    from .benchsupport import task_placement

    proc = getattr(d.selector, "_proc", None)
    ctl_t = task_placement(os.getpid(), control_tid) if control_tid else []
    wk = task_placement(proc.pid) if proc is not None else []
    ok_c = bool(ctl_t) and all(t["policy"] == "SCHED_FIFO" and t["rt_priority"] == LOOP_PRIORITY
                               and t["cpus_allowed"] == str(ctl) for t in ctl_t)
    ok_w = bool(wk) and all(t["policy"] == "SCHED_OTHER" and t["nice"] == 10 and t["cpus_allowed"] == str(other)
                            for t in wk)
    return {"control_thread": ctl_t, "worker": wk, "worker_threads": len(wk), "ok": ok_c and ok_w,
            "control_ok": ok_c, "worker_ok": ok_w}


def run_daemon(hz: float, active: bool, seconds: int, skip_s: float = LOOP_SKIP_S, cyclictest_cpu: int | None = None,
               load_block_s: float | None = None) -> dict:
    """One run: the daemon RUNNING (paper trajectory, full table) against the stand-in plant in its own
    process (virtual CAN bridged by a socketpair; pose and obstacle over zenoh loopback at 100 Hz), its own
    selector worker on the full table (active) or with submissions disabled (inactive), and cyclictest
    (same SCHED_FIFO priority and period, on the selection CPU unless `cyclictest_cpu`) for
    `skip_s + seconds`. The loop's lateness and cyclictest's latencies are both taken over the same
    window: the `seconds` after the first `skip_s` of cyclictest's run.

    load_block_s: the daemon's selection disabled, and a `benchsupport.SelectionLoad` at the worker's
    placement runs back-to-back full-table selections in random blocks of that length, idle in the
    others, over the window: out["load"] compares the loop's (and cyclictest's) lateness in the loaded
    blocks with the idle ones of the same run."""
    import threading

    from .benchsupport import PlantProcess
    from .io.zenoh_config import free_port, loopback
    from .runtime.daemon import Daemon
    import can

    period_us = int(round(1e6 / hz))
    total = int(seconds + math.ceil(skip_s))
    port = free_port()
    ch = f"bench-{os.getpid()}-{hz}-{int(active)}-{time.monotonic_ns()}"
    b, ctl, other = _rig_build(hz, ch, port)
    ct_cpu = other if cyclictest_cpu is None else cyclictest_cpu
    bus = can.Bus(interface="virtual", channel=ch)
    d = Daemon(b, can_bus=bus, zenoh_config=loopback(port, listen=True))
    # bench instrumentation: the wake time of every tick beside its lateness, and when each selection was
    # submitted and how long the worker took, to compare the ticks while the worker computes with the rest
    d.loop.lateness = _TimedRing(max(d.loop.lateness._a.shape[0], int((total + 2) * hz)))
    submitted, took, taken = {}, {}, {}
    plant = None
    th = None
    ct = None
    load = None
    t_ct0 = None
    try:
        d.open()
        if not active:
            d.selector.submit = lambda *a, **k: None  # selection disabled; the worker process stays
        else:
            _submit, _take = d.selector.submit, d.selector.take

            def submit(seq, *a, **k):
                submitted[seq] = time.monotonic()
                return _submit(seq, *a, **k)

            def take(seq, *a, **k):
                taken[seq] = time.monotonic()
                r = _take(seq, *a, **k)
                if r is not None:
                    took[seq] = r.elapsed_ms / 1e3
                return r

            d.selector.submit, d.selector.take = submit, take
        plant = PlantProcess(b, ch, zenoh_port=port, pose_hz=100.0, seconds=total + 30.0, cpu=other)
        th = threading.Thread(target=d.run, kwargs={"until": time.monotonic() + total + 20.0}, name="amrd-loop",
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
        time.sleep(0.2)
        if load_block_s:
            from .benchsupport import SelectionLoad

            t_load = time.monotonic() + skip_s + 0.3  # the load's process starts (imports) meanwhile
            load = SelectionLoad(other, int(b.section("realtime")["selection_nice"] or 0), t_load,
                                 seconds - 0.8, load_block_s, seed=int(hz))
        t_ct0 = time.monotonic()
        ct = _cyclictest(total, period_us, prio=LOOP_PRIORITY, cpu=ct_cpu)
        d.loop.lateness.clear()
        d.tick_ring.clear()
        d.pose_to_can.clear()
        ov0, sk0, sel0, late0, tk0 = d.loop.overruns, d.loop.skipped, d.sel_count, d.sel_late, d.loop.ticks
        time.sleep(skip_s)
        n_skip = len(d.loop.lateness)  # the loop's ticks in the left-out start-up part
        time.sleep(2.0)
        placement = _placement(d, th.native_id, ctl, other)  # while RUNNING, inside the window
        time.sleep(max(0.0, total - skip_s - 2.0))
        lat_all = d.loop.lateness.values() * 1e6
        t_all = d.loop.lateness.times()  # the loop thread goes on adding: cut both to the same ticks
        lat_all, t_all = lat_all[: min(len(lat_all), len(t_all))], t_all[: min(len(lat_all), len(t_all))]
        st = d.stats
        state = d.state
        out = {"active": active, "state": state, "ticks": d.loop.ticks - tk0, "overruns": d.loop.overruns - ov0,
               "skipped": d.loop.skipped - sk0, "selections": d.sel_count - sel0,
               "selection_late": d.sel_late - late0, "selection_last_ms": d.sel_last_ms,
               "lateness_us": _lat_stats(lat_all[n_skip:]),
               "lateness_us_with_startup": _lat_stats(lat_all),
               "tick_us": {k: st["tick_us"][k] for k in ("p50", "p99", "max")},
               "pose_to_can_us": {k: st["pose_to_can_us"][k] for k in ("p50", "p99", "max", "n")},
               "realtime": {r["knob"]: r["detail"] if r["applied"] else f"NOT applied: {r['detail']}"
                            for r in d.realtime_report if r["requested"]},
               "placement": placement, "control_cpu": ctl, "selection_cpu": other, "cyclictest_cpu": ct_cpu,
               "in_selection": _in_selection(lat_all[n_skip:], t_all[n_skip:], 1.0 / hz, submitted, took, taken)}
        if load is not None:
            out["load"] = {"blocks_s": load_block_s, **load.result()}
            out["load"]["loop"] = _on_off(lat_all[n_skip:], t_all[n_skip:], out["load"]["blocks"])
        if state != "RUNNING":
            out["stop_reason"] = d.stop_reason or d.fault_reason
    finally:
        if load is not None:
            load.close()
        d.request_shutdown()
        if th is not None:
            th.join(timeout=10.0)
        d.close()
        if plant is not None:
            plant.close()
        bus.shutdown()
    so = ""
    if ct is not None:
        try:
            so, _ = ct.communicate(timeout=total + 10)
        except subprocess.TimeoutExpired:
            os.kill(ct.pid, signal.SIGINT)
            so, _ = ct.communicate(timeout=5)
    cyc = _parse_verbose(so, period_us, skip_s)
    out["cyclictest_us"] = _lat_stats(cyc)
    if "load" in out:  # cyclictest's cycle i woke at about t_ct0 + (i + 1) period
        idx, lat_c = _parse_verbose(so, period_us, skip_s, with_index=True)
        out["load"]["cyclictest"] = _on_off(lat_c, t_ct0 + (idx + 1) * period_us * 1e-6, out["load"]["blocks"])
        del out["load"]["blocks"]
    out["cyclictest_us_with_startup"] = _lat_stats(_parse_verbose(so, period_us, 0.0))
    lat, cy = out["lateness_us"], out["cyclictest_us"]
    out["ratio_p99_vs_cyclictest"] = lat["p99"] / cy["p99"] if lat["p99"] is not None and cy["p99"] else None
    return out


class _TimedRing:
    """The loop's lateness ring (runtime.loop.Ring interface) that also keeps each sample's wake time."""

    def __init__(self, size: int):
        import numpy as np

        from .runtime.loop import Ring

        self._ring = Ring(size)
        self._a = self._ring._a
        self._t = np.zeros(size)

    def add(self, x: float) -> None:
        self._t[self._ring._i] = time.monotonic()
        self._ring.add(x)

    def __len__(self) -> int:
        return len(self._ring)

    def values(self):
        return self._ring.values()

    def times(self):
        return self._t[: len(self._ring)].copy()

    def stats(self, scale: float = 1.0) -> dict:
        return self._ring.stats(scale)

    def clear(self) -> None:
        self._ring.clear()

    @property
    def max_all(self) -> float:
        return self._ring.max_all


SELECTION_MARGIN_S = 0.002  # the worker's unpickling and pickling around its elapsed_ms


def _in_selection(lat_us, t, period: float, submitted: dict, took: dict, taken: dict) -> dict | None:
    """Within one active run, what the selection does to the loop: the ticks that woke while the worker
    computed (from the tick before the submission to submission + elapsed_ms + SELECTION_MARGIN_S) or
    around the hand-over at t_k (the tick that takes the result and the two after it) against the
    others, in the same run and so under the same machine state.
      change  p99 of all the run's ticks / p99 of the ticks outside those windows - 1: how much the
              selection moved the run's p99 (only these ticks carry its work: the worker's computation
              and the daemon's submit and take)
      exceed  ticks in the windows later than the other ticks' p99: about 1 % of them if the
              selection does not disturb the loop"""
    import numpy as np

    win = [(t0 - period, t0 + took[k] + SELECTION_MARGIN_S) for k, t0 in submitted.items() if k in took]
    win += [(t1 - period, t1 + 2.0 * period) for t1 in taken.values()]
    if not win or len(lat_us) == 0:
        return None
    inside = np.zeros(len(t), dtype=bool)
    for a, b in win:
        inside |= (t >= a) & (t <= b)
    li, lo = lat_us[inside], lat_us[~inside]
    if li.size == 0 or lo.size < 100:
        return None
    p99_out = float(np.percentile(lo, 99))
    p99_all = float(np.percentile(lat_us, 99))
    return {"n_in": int(li.size), "n_out": int(lo.size), "p50_in_us": float(np.median(li)),
            "p50_out_us": float(np.median(lo)), "max_in_us": float(li.max()), "p99_out_us": p99_out,
            "p99_all_us": p99_all, "change": p99_all / p99_out - 1.0 if p99_out > 0 else None,
            "exceed": int((li > p99_out).sum()), "selections": len(took),
            "worker_ms_median": float(np.median([took[k] for k in took])) * 1e3 if took else None}


def _spread(x) -> dict:
    x = [v for v in x if v is not None]
    if not x:
        return {"median": None, "min": None, "max": None, "values": []}
    return {"median": _med(x), "min": float(min(x)), "max": float(max(x)), "values": [float(v) for v in x]}


def summarize_loop(runs: list[dict]) -> dict:
    """Per rate, from the alternating runs: per condition the per-run loop p99, cyclictest p99 and their
    ratio (median, min, max over runs); the judged figures:
      vs_cyclictest     median over the active runs of loop_p99 / cyclictest_p99 (same run, same window)
      selection_change  median active ratio / median inactive ratio - 1 (the OS's own wake-up latency,
                        measured at the same time, divided out)
    and, reported: raw_p99_change (median active loop p99 / median inactive loop p99 - 1), the paired
    changes (each inactive/active pair's ratio change) and how many pairs the active run was worse in."""
    out = {}
    for cond in ("inactive", "active"):
        rs = [r for r in runs if bool(r["active"]) == (cond == "active")]
        out[cond] = {"runs": len(rs),
                     "loop_p99_us": _spread([r["lateness_us"]["p99"] for r in rs]),
                     "cyclictest_p99_us": _spread([r["cyclictest_us"]["p99"] for r in rs]),
                     "ratio": _spread([r["ratio_p99_vs_cyclictest"] for r in rs]),
                     "loop_max_us": _spread([r["lateness_us"]["max"] for r in rs]),
                     "states": sorted({r["state"] for r in rs}),
                     "overruns": sum(r["overruns"] for r in rs), "ticks": sum(r["ticks"] for r in rs),
                     "selections": sum(r["selections"] for r in rs),
                     "selection_late": sum(r["selection_late"] for r in rs)}
    ra, ri = out["active"]["ratio"]["median"], out["inactive"]["ratio"]["median"]
    la, li = out["active"]["loop_p99_us"]["median"], out["inactive"]["loop_p99_us"]["median"]
    out["vs_cyclictest"] = ra
    out["selection_change"] = ra / ri - 1.0 if ra is not None and ri else None
    out["raw_p99_change"] = la / li - 1.0 if la is not None and li else None
    pairs = [(runs[i], runs[i + 1]) for i in range(0, len(runs) - 1, 2)]
    pc = []
    for p in pairs:
        a = next(r for r in p if r["active"])
        i = next(r for r in p if not r["active"])
        if a["ratio_p99_vs_cyclictest"] is not None and i["ratio_p99_vs_cyclictest"]:
            pc.append(a["ratio_p99_vs_cyclictest"] / i["ratio_p99_vs_cyclictest"] - 1.0)
    out["paired_change"] = _spread(pc)
    out["pairs_active_worse"] = f"{sum(c > 0 for c in pc)}/{len(pc)}"
    out["placement_ok"] = all(r["placement"]["ok"] for r in runs)
    ins = [r["in_selection"] for r in runs if r["active"] and r.get("in_selection")]
    if ins:
        n_in = sum(x["n_in"] for x in ins)
        out["in_run"] = {"runs": len(ins), "ticks_in_selection": n_in, "exceed": sum(x["exceed"] for x in ins),
                         "change": _spread([x["change"] for x in ins if x["change"] is not None]),
                         "exceed_fraction": sum(x["exceed"] for x in ins) / n_in if n_in else None,
                         "p50_in_over_out": _spread([x["p50_in_us"] / x["p50_out_us"] for x in ins if x["p50_out_us"] > 0]),
                         "worker_ms_median": _med([x["worker_ms_median"] for x in ins])}
    else:
        out["in_run"] = None
    return out


def _bench_loop(quick: bool, pairs_override: int | None = None) -> dict:
    """Loop lateness of the running daemon at 100 and 500 Hz beside cyclictest: `pairs` inactive/active
    pairs of short runs per rate, alternating in ABBA order (inactive-active, active-inactive, ...) so that
    a drift of the host's load falls on both conditions alike; every run measures the loop and cyclictest
    over the same window, after its start-up second."""
    pairs, seconds = (LOOP_PAIRS_QUICK, LOOP_SECONDS_QUICK) if quick else (LOOP_PAIRS, LOOP_SECONDS)
    pairs = pairs_override or pairs
    out = {"method": {"pairs": pairs, "seconds_per_run": seconds, "skip_s": LOOP_SKIP_S, "order": "ABBA",
                      "priority": LOOP_PRIORITY}}
    for hz in (100, 500):
        runs = []
        for k in range(pairs):
            for active in ((False, True) if k % 2 == 0 else (True, False)):
                runs.append(run_daemon(hz, active, seconds))
        out[f"{hz}hz"] = {"runs": runs, **summarize_loop(runs)}
        # the worker's load alone, within one run: back-to-back selections in random blocks vs idle blocks
        lr = run_daemon(hz, False, LOAD_SECONDS_QUICK if quick else LOAD_SECONDS, load_block_s=LOAD_BLOCK_S)
        out[f"{hz}hz"]["load"] = lr.get("load")
        out[f"{hz}hz"]["load_run"] = {k: v for k, v in lr.items() if k != "load"}
    out["method"]["load"] = {"seconds": LOAD_SECONDS_QUICK if quick else LOAD_SECONDS, "block_s": LOAD_BLOCK_S}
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
    only_loop = bool(getattr(args, "only_loop", False))
    if only_loop and args.skip_loop:
        print("amrd bench: --only-loop and --skip-loop exclude each other", file=sys.stderr)
        return 2
    doc = {"threads": 1, "cpu": cpus[-1] if cpus else None, "quick": bool(args.quick)}
    gc.collect()
    if not only_loop:
        doc["tick_us"] = bench_tick(args.quick)
        doc["kernel_cost"] = bench_kernel_cost()
        doc["daemon_tick_us"] = bench_daemon_tick(args.quick)
        doc["select_ms"] = bench_select(args.quick)
        doc["beam"] = bench_beam(args.quick)
    if cpus:
        os.sched_setaffinity(0, set(cpus))
    if args.skip_loop:
        doc["loop"] = {"skipped": "--skip-loop"}
    else:
        doc["loop"] = bench_loop(args.quick, getattr(args, "loop_pairs", None))
    lp0 = doc["loop"]
    if "skipped" in lp0:
        doc["pose_to_can_us"] = {"skipped": "needs the loop runs"}
    else:  # the daemon's own figure: pose payload stamp (plant process, zenoh loopback) -> the CAN write using it
        doc["pose_to_can_us"] = {f"{k}_{'active' if r['active'] else 'inactive'}": r["pose_to_can_us"]
                                 for k in ("100hz", "500hz") for r in lp0[k]["runs"][:2]}
    checks = {}
    if not only_loop:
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
            s_ = lp[f"{hz}hz"]
            r, ch = s_["vs_cyclictest"], s_["selection_change"]
            checks[f"loop {hz} Hz active p99 <= 1.5x cyclictest (median per-run ratio)"] = (
                r is not None and r <= TARGETS["loop_vs_cyclictest_p99"])
            checks[f"loop {hz} Hz selection moves p99/cyclictest < +10 % (median ratio, active vs inactive runs)"] = (
                ch is not None and ch < TARGETS["loop_selection_p99_change"])
            checks[f"loop {hz} Hz placement (control SCHED_FIFO {LOOP_PRIORITY} cpu 0, worker SCHED_OTHER nice 10 cpu 1)"] = (
                s_["placement_ok"])
    doc["checks"] = {k: _pf(v) for k, v in checks.items()}
    doc["elapsed_s"] = time.monotonic() - t0
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"amrd bench ({'quick, ' if args.quick else ''}1 thread, pinned to cpu {doc['cpu']}; medians over repeated runs)")
    if not only_loop:
        for n in (4, 8, 12, 16):
            print(f"  tick_us n{n:<2d}          p50 {tk[f'n{n}']['p50']:8.1f}   p99 {tk[f'n{n}']['p99']:8.1f}")
        print(f"  tick ratio n16/n8     p50 {tk['ratio_n16_n8']['p50']:8.2f}   p99 {tk['ratio_n16_n8']['p99']:8.2f}   (target p99 <= 2.5)")
        print(f"  tick_us n8 p99 target <= 150; control step: {tk['kernel']}")
        rn = tk["ratio_numpy_kernel_n8"]
        print(f"  tick_us n8 numpy path p50 {tk['n8_numpy']['p50']:8.1f}   p99 {tk['n8_numpy']['p99']:8.1f}   "
              f"(numpy / {tk['kernel']}: p50 {rn['p50']:.1f}x, p99 {rn['p99']:.1f}x)")
        kc = doc["kernel_cost"]
        if "error" in kc:
            print(f"  kernel cost: {kc['error']}")
        else:
            print(f"  kernel cost (fresh process, import amrd.control.step, cache warm): numba {kc['numba']['import_s']:.2f} s, "
                  f"RSS {kc['numba']['rss_mb']:.0f} MB; numpy {kc['numpy']['import_s']:.2f} s, RSS {kc['numpy']['rss_mb']:.0f} MB")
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
        m = lp["method"]
        print(f"  loop: {m['pairs']} inactive/active pairs per rate, ABBA order, {m['seconds_per_run']} s per run after a "
              f"left-out start-up second; per run the loop's p99 lateness and cyclictest's p99 (SCHED_FIFO "
              f"{m['priority']}, same period) over the same window")
        f0 = lambda v, d=0: "-" if v is None else f"{v:.{d}f}"
        for hz in (100, 500):
            s_ = lp[f"{hz}hz"]
            for cond in ("inactive", "active"):
                c = s_[cond]
                lo, cy, ra = c["loop_p99_us"], c["cyclictest_p99_us"], c["ratio"]
                print(f"  loop {hz}hz_{cond:8s} {'/'.join(c['states'])}: loop p99 median {f0(lo['median'])} us "
                      f"[{f0(lo['min'])}..{f0(lo['max'])}], cyclictest p99 median {f0(cy['median'])} us "
                      f"[{f0(cy['min'])}..{f0(cy['max'])}], ratio median {f0(ra['median'], 2)} "
                      f"[{f0(ra['min'], 2)}..{f0(ra['max'], 2)}] over {c['runs']} runs; overruns {c['overruns']}/{c['ticks']}, "
                      f"selections {c['selections']}, t_k without a result {c['selection_late']}")
            r, ch, raw, pc = s_["vs_cyclictest"], s_["selection_change"], s_["raw_p99_change"], s_["paired_change"]
            pct = lambda v: "-" if v is None else f"{100 * v:+.0f} %"
            print(f"  loop {hz}hz active p99 / cyclictest p99 (median per-run ratio) {f0(r, 2)} (target <= 1.5) "
                  f"[{_pf(r is not None and r <= TARGETS['loop_vs_cyclictest_p99'])}]")
            ir = s_.get("in_run")
            if ir:
                icg = ir["change"]
                print(f"  loop {hz}hz in-run: {ir['ticks_in_selection']} ticks woke while the worker computed or around "
                      f"the hand-over (median {ir['worker_ms_median']:.1f} ms per selection, {ir['runs']} active runs); "
                      f"{ir['exceed']} of them ({100 * ir['exceed_fraction']:.1f} %) later than the other ticks' p99 "
                      f"(about 1 % if selection does not disturb the loop); p50 in/out median "
                      f"{ir['p50_in_over_out']['median']:.2f}; without those ticks the run's p99 changes by "
                      f"{pct(icg['median'])} [{pct(icg['min'])}..{pct(icg['max'])}] (reported)")
            ld = s_.get("load")
            if ld:
                lo_, cy_ = ld["loop"], ld["cyclictest"]
                print(f"  loop {hz}hz load run: {ld['selections']} back-to-back selections in random {ld['blocks_s']} s blocks "
                      f"(worker placement) vs idle blocks, one run: loop p99 loaded {f0(lo_['on']['p99'])} / idle "
                      f"{f0(lo_['off']['p99'])} us ({pct(lo_['p99_change'])}); cyclictest p99 loaded {f0(cy_['on']['p99'])} / "
                      f"idle {f0(cy_['off']['p99'])} us ({pct(cy_['p99_change'])}) (reported)")
            print(f"  loop {hz}hz selection moves p99/cyclictest by {pct(ch)} (median ratio active vs inactive runs; target "
                  f"< +10 %) [{_pf(ch is not None and ch < TARGETS['loop_selection_p99_change'])}]; raw median loop p99 "
                  f"{pct(raw)} (reported); paired changes median {pct(pc['median'])} [{pct(pc['min'])}..{pct(pc['max'])}], "
                  f"active worse in {s_['pairs_active_worse']} pairs")
        pl = lp["500hz"]["runs"][-1]["placement"]
        ct_ = pl["control_thread"][0] if pl["control_thread"] else {}
        wk = pl["worker"]
        print(f"  loop placement (/proc, while RUNNING): control thread {ct_.get('policy')} {ct_.get('rt_priority')} "
              f"cpus {ct_.get('cpus_allowed')}; worker {len(wk)} thread(s) "
              f"{sorted({(t['policy'], t['nice'], t['cpus_allowed']) for t in wk})}; "
              f"all runs as built: {lp['100hz']['placement_ok'] and lp['500hz']['placement_ok']}; "
              f"cyclictest on cpu {lp['500hz']['runs'][-1]['cyclictest_cpu']}")
        print(f"  loop realtime knobs: {lp['500hz']['runs'][-1]['realtime']}")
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
