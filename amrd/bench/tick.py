"""The control update alone and the daemon's whole tick: `tick_us` (n = 4, 8, 12, 16 and the numpy path),
`kernel_cost` (what the compiled kernel costs a process), `daemon_tick_us` (the tick with its CAN I/O)."""
from __future__ import annotations

import contextlib
import gc
import json
import os
import subprocess
import sys
import time

from amrd.bench.common import med, pct, scaled_build
from amrd.bench.support import StandInPlant
from amrd.build.config import load_build
from amrd.control.step import KERNEL, control_step, control_step_numpy
from amrd.control.trajectory import paper_trajectory
from amrd.io.links import make_daemon
from amrd.model.modes import mode_table
from amrd.runtime.clock import SteppedClock, TiedWallClock
from amrd.runtime.daemon import Daemon
from amrd.runtime.ports import NullNet


def bench_tick(quick: bool) -> dict:
    """One control update: A, B, the smooth input with its projection (kappa != 0), w_dot, and the guards
    (singularity and stability margin of the current mode), via control_step(..., margin=True)."""
    import numpy as np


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
        res[f"n{n}"] = {"p50": med([s[0] for s in samples[n]]), "p99": med([s[1] for s in samples[n]])}
    res["n8_numpy"] = {"p50": med([s[0] for s in samples["n8_numpy"]]), "p99": med([s[1] for s in samples["n8_numpy"]])}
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
        out[name] = {"import_s": med([v["import_s"] for v in vals]), "rss_mb": med([v["rss_mb"] for v in vals])}
    return out


@contextlib.contextmanager
def lockstep_rig(hz: float = 500.0, channel: str | None = None, fd: bool = False, table: str | None = "full"):
    """The daemon RUNNING in lock-step against the protocol's reference nodes (`amrd.testing.standin.StandInPlant`)
    on a python-can virtual bus: paper-n8 at `hz` (classic or FD CAN; mode table `table`, None: the build's),
    paper trajectory with the paper's obstacle, inline selector, in-process pose (NullNet), SteppedClock with
    pose stamps on it (TiedWallClock). Yields (daemon, step): step() runs one tick and returns (its wall time [s],
    whether it submitted a selection); the buses are shut when the block ends."""
    import can

    ch = channel or f"bench-tick-{os.getpid()}"
    changes = {"control": {"rate_hz": float(hz)}, "can": {"interface": "virtual", "channel": ch, "fd": bool(fd)},
               "realtime": {"selection_worker": "inline", "freeze_gc": False}}
    if table is not None:
        changes["modes"] = {"table": table}
    b = load_build("paper-n8").with_changes(**changes)
    dbus = can.Bus(interface="virtual", channel=ch)
    pbus = can.Bus(interface="virtual", channel=ch)
    plant = StandInPlant(b, pbus)
    clock = SteppedClock(100.0)
    wall = TiedWallClock(clock)  # the stamps' age in virtual time: a host faster or slower than real time is no stale pose
    net = NullNet()
    d = make_daemon(b, clock=clock, can_bus=dbus, net_port=net, wall_clock=wall)
    submitted = [0]  # selections submitted so far
    d.selector.on_submit.append(lambda seq, pred: submitted.__setitem__(0, submitted[0] + 1))
    seq = [0]

    def step():
        seq[0] += 1
        net.put_pose({"seq": seq[0], "stamp": wall.now(), "w": [float(x) for x in plant.w]})
        if seq[0] % 5 == 0:  # the paper's obstacle at 100 Hz (as the loop bench's plant publishes it)
            net.put_obstacles({"seq": seq[0], "stamp": wall.now(),
                               "obstacles": [{"p": [-0.3, 0.01 * (plant.t % 20.0) - 0.1]}]})
        sub = submitted[0]
        t0 = time.perf_counter()
        d.tick()
        dt = time.perf_counter() - t0
        plant.pump()
        clock.advance(d.period)
        return dt, sub != submitted[0]

    try:
        d.open()
        plant.heartbeats()
        for _ in range(20):
            step()
        d.handle_command("trajectory", b'{"type":"paper"}')
        d.handle_command("start", b"{}")
        step()
        if d.state != "RUNNING":
            raise RuntimeError(f"rig daemon not RUNNING: {d.state} {d.stop_reason or d.fault_reason}")
        gc.collect()
        yield d, step
    finally:
        d.close()
        pbus.shutdown()
        dbus.shutdown()


def daemon_tick_rig(hz: float = 500.0, ticks: int = 3000, channel: str | None = None):
    """The daemon's whole tick (CAN read + decode, guards, control_step, CAN write, telemetry) in lock-step
    (`lockstep_rig`, full mode table) for `ticks` ticks or until it leaves RUNNING; the ticks that ran a
    selection inline are left out (the daemon runs it in a worker). Returns the per-tick wall times [s]
    (np.ndarray) and the daemon."""
    import numpy as np

    times = []
    with lockstep_rig(hz, channel) as (d, step):
        for _ in range(int(ticks)):
            dt, selected = step()
            if d.state != "RUNNING":
                break
            if not selected:
                times.append(dt)
    return np.asarray(times), d


def bench_daemon_tick(quick: bool) -> dict:
    """`daemon_tick_us` {p50, p99}: the daemon's whole tick with I/O on the virtual bus (see daemon_tick_rig)."""
    reps, ticks = (2, 800) if quick else (5, 2500)
    p50, p99, n, modes = [], [], 0, set()
    for r in range(reps):
        ts, d = daemon_tick_rig(500.0, ticks, channel=f"bench-tick-{os.getpid()}-{r}")
        p50.append(pct(ts, 50) * 1e6)
        p99.append(pct(ts, 99) * 1e6)
        n += len(ts)
        modes.add(d.counters["mode_switches"])
    return {"p50": med(p50), "p99": med(p99), "ticks": n, "rate_hz": 500.0, "mode_switches": max(modes)}

