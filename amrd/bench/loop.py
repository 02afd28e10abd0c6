"""The loop with the daemon running (`loop`): its wake-up lateness at 100 and 500 Hz beside cyclictest's, with
its selection worker active and inactive (paused), in alternating short runs (ABBA) and a within-run
selection-load run. The daemon is measured through its observer hooks (`FixedRateLoop.observers`,
`Selector.on_submit` / `on_take`), never patched."""
from __future__ import annotations

import json
import math
import os
import time

from amrd.bench import cyclictest
from amrd.bench.common import lat_stats, loop_cpu, other_cpus
from amrd.bench.loop_stats import in_selection, on_off, summarize_loop
from amrd.bench.sequential import MAX_PAIRS, MIN_PAIRS, Sequential, run_sequential
from amrd.bench.support import PlantProcess, plant_bus
from amrd.bench.support import task_placement
from amrd.build.config import load_build
from amrd.io.links import make_daemon
from amrd.io.zenoh.config import free_port, loopback
from amrd.runtime.daemon import Daemon
from firmware_protocol.busload import bus_load


LOOP_PRIORITY = 50  # SCHED_FIFO priority of the daemon's control thread and of cyclictest

# inactive/active pairs per rate (ABBA order): the sequential rule (bench/sequential.py) looks from MIN_PAIRS on
# and stops at MAX_PAIRS (--loop-pairs N: the maximum); quick: two pairs, a smoke run (mostly UNDECIDED)
LOOP_PAIRS_QUICK = 2

LOOP_SECONDS, LOOP_SECONDS_QUICK = 5, 3  # measured seconds per run (integers: cyclictest -D)

LOAD_SECONDS, LOAD_SECONDS_QUICK, LOAD_BLOCK_S = 14, 5, 0.3  # the within-run selection-load run per rate

LOOP_SKIP_S = 1.0  # the first second of each run's window is left out (cyclictest's and the loop's)

RUN_TRIES = 3  # a run whose daemon does not reach RUNNING (a fault at start-up on this VM) is run again


def bench_loop(quick: bool, pairs: int | None = None, fd: bool | None = None) -> dict:
    """fd: True / False forces CAN FD / classic at every rate; None (default) takes, per rate, the protocol
    that carries it on the wire (`protocol_for`)."""
    try:
        from amrd.runtime.daemon import Daemon  # noqa: F401
    except Exception as e:  # pragma: no cover
        return {"skipped": f"daemon not available ({type(e).__name__}: {e})"}
    try:
        return _bench_loop(quick, pairs, run=run_daemon, fd=fd)
    except Exception as e:
        return {"skipped": f"loop bench failed: {type(e).__name__}: {e}"}


BUS_LOAD_MAX = 0.5  # a protocol carries a rate when its worst-case bus load stays under this


def protocol_for(hz: float, n_nodes: int = 8) -> bool:
    """Whether the rig runs CAN FD at `hz`: classic where it carries the rate under BUS_LOAD_MAX
    (firmware_protocol.busload: 8 nodes up to 147 Hz), FD above. A classic rig at 500 Hz would move 167 %
    of a real bus's capacity through the virtual one, a load no robot can have."""

    return bus_load(n_nodes, hz).load >= BUS_LOAD_MAX


def _rig_build(hz: float, channel: str, port: int, fd: bool = False):
    """paper-n8 on the full table at `hz`, virtual CAN (protocol 2, CAN FD, when `fd`), zenoh loopback;
    control thread SCHED_FIFO on the first CPU (the first isolated one where the kernel isolates CPUs:
    common.loop_cpu), the selection worker on the last other one at nice +10; timeouts widened for this VM's
    steal."""

    b = load_build("paper-n8")
    ctl = loop_cpu()
    other = other_cpus(ctl)[-1]
    return b.with_changes(
        control={"rate_hz": float(hz)}, modes={"table": "full"},
        can={"interface": "virtual", "channel": channel, "fd": bool(fd)},
        zenoh={"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"], "connect": [], "multicast_scouting": False},
        safety={"pose_timeout_s": 0.5, "feedback_timeout_s": 0.4, "heartbeat_timeout_s": 1.5},
        realtime={"sched_fifo_priority": LOOP_PRIORITY, "cpu_affinity": [ctl], "selection_cpu": [other],
                  "selection_nice": 10, "freeze_gc": True, "selection_worker": "process"}), ctl, other


def _placement(d, control_tid: int | None, ctl: int, other: int) -> dict:
    """What the kernel reports for the control thread and every thread of the selection worker process,
    and whether that is what the build asks for (control: SCHED_FIFO LOOP_PRIORITY on `ctl` only; worker:
    SCHED_OTHER, nice 10, on `other` only)."""

    pid = d.selector.worker_pid
    ctl_t = task_placement(os.getpid(), control_tid) if control_tid else []
    wk = task_placement(pid) if pid is not None else []
    ok_c = bool(ctl_t) and all(t["policy"] == "SCHED_FIFO" and t["rt_priority"] == LOOP_PRIORITY
                               and t["cpus_allowed"] == str(ctl) for t in ctl_t)
    ok_w = bool(wk) and all(t["policy"] == "SCHED_OTHER" and t["nice"] == 10 and t["cpus_allowed"] == str(other)
                            for t in wk)
    return {"control_thread": ctl_t, "worker": wk, "worker_threads": len(wk), "ok": ok_c and ok_w,
            "control_ok": ok_c, "worker_ok": ok_w}


class TickLog:
    """Loop observer: the wake time and lateness [s] of each tick, in preallocated arrays (`size` ticks;
    later ones are counted in `dropped`). Written by the loop's thread; `values()` reads one consistent
    prefix."""

    def __init__(self, size: int):
        import numpy as np

        self.t = np.zeros(int(size))
        self.lateness = np.zeros(int(size))
        self.n = 0
        self.dropped = 0

    def __call__(self, start: float, lateness: float, duration: float) -> None:
        i = self.n
        if i < self.t.shape[0]:
            self.t[i] = start
            self.lateness[i] = lateness
            self.n = i + 1  # published after the values
        else:
            self.dropped += 1

    def values(self):
        """(wake times, lateness) of the ticks logged so far."""
        n = self.n
        return self.t[:n].copy(), self.lateness[:n].copy()


class SelectionLog:
    """Selector observers: when each selection was submitted and taken (time.monotonic, the loop's clock in
    real time) and how long the worker computed it [s]."""

    def __init__(self):
        self.submitted_at: dict[int, float] = {}
        self.taken_at: dict[int, float] = {}
        self.took: dict[int, float] = {}

    def submitted(self, seq: int, pred) -> None:
        self.submitted_at[seq] = time.monotonic()

    def taken(self, seq: int, result) -> None:
        self.taken_at[seq] = time.monotonic()
        if result is not None:
            self.took[seq] = result.elapsed_ms / 1e3


def run_daemon(hz: float, active: bool, seconds: int, skip_s: float = LOOP_SKIP_S, cyclictest_cpu: int | None = None,
               load_block_s: float | None = None, fd: bool = False) -> dict:
    """One run: the daemon RUNNING (paper trajectory, full table) against the stand-in plant in its own
    process (on the cross-process stand-in bus, amrd.testing.socketbus; pose and obstacle over zenoh loopback at 100 Hz), its own
    selector worker on the full table (active) or with submissions disabled (inactive), and cyclictest
    (same SCHED_FIFO priority and period, on the selection CPU unless `cyclictest_cpu`) for
    `skip_s + seconds`. The loop's lateness and cyclictest's latencies are both taken over the same
    window: the `seconds` after the first `skip_s` of cyclictest's run.

    load_block_s: the daemon's selection disabled, and an `amrd.bench.support.SelectionLoad` at the worker's
    placement runs back-to-back full-table selections in random blocks of that length, idle in the
    others, over the window: out["load"] compares the loop's (and cyclictest's) lateness in the loaded
    blocks with the idle ones of the same run."""
    import threading

    period_us = int(round(1e6 / hz))
    total = int(seconds + math.ceil(skip_s))
    port = free_port()
    ch = f"bench-{os.getpid()}-{hz}-{int(active)}-{time.monotonic_ns()}"
    b, ctl, other = _rig_build(hz, ch, port, fd)
    ct_cpu = other if cyclictest_cpu is None else cyclictest_cpu
    bus, plant_end = plant_bus(ch)
    d = make_daemon(b, can_bus=bus, zenoh_config=loopback(port, listen=True))
    ticks = TickLog(int((total + 2) * hz))  # attached at the start of the window
    sel = SelectionLog()
    plant = None
    th = None
    ct = None
    load = None
    t_ct0 = None
    try:
        d.open()
        _watch_selection(d, sel, active)
        plant = PlantProcess(b, plant_end, zenoh_port=port, pose_hz=100.0, seconds=total + 30.0, cpu=other)
        plant.wait_ready(bus)
        th = threading.Thread(target=d.run, kwargs={"until": time.monotonic() + total + 20.0}, name="amrd-loop",
                              daemon=True)
        th.start()
        _start_paper(d)
        time.sleep(0.2)
        if load_block_s:
            from amrd.bench.support import SelectionLoad

            t_load = time.monotonic() + skip_s + 0.3  # the load's process starts (imports) meanwhile
            load = SelectionLoad(other, int(b.realtime.selection_nice or 0), t_load,
                                 seconds - 0.8, load_block_s, seed=int(hz))
        t_ct0 = time.monotonic()
        ct = cyclictest.start_verbose(total, period_us, prio=LOOP_PRIORITY, cpu=ct_cpu)
        d.loop.observers.append(ticks)
        d.tick_ring.clear()
        d.pose_to_can.clear()
        c0 = _counters(d)
        time.sleep(skip_s)
        n_skip = ticks.n  # the loop's ticks in the left-out start-up part
        time.sleep(2.0)
        placement = _placement(d, th.native_id, ctl, other)  # while RUNNING, inside the window
        time.sleep(max(0.0, total - skip_s - 2.0))
        t_all, lat_all = ticks.values()
        lat_all = lat_all * 1e6
        out = _window_figures(d, hz, active, c0, lat_all, t_all, n_skip, sel, placement,
                              {"control_cpu": ctl, "selection_cpu": other, "cyclictest_cpu": ct_cpu})
        if load is not None:
            out["load"] = {"blocks_s": load_block_s, **load.result()}
            out["load"]["loop"] = on_off(lat_all[n_skip:], t_all[n_skip:], out["load"]["blocks"])
        if out["state"] != "RUNNING":
            out["stop_reason"] = d.stop_reason or d.fault_reason
    finally:
        _stop_rig(d, th, plant, load, bus)
        plant_end.close()  # the plant's process has its copy (closed here already once it started)
    so = cyclictest.communicate(ct, total + 10) if ct is not None else ""
    _cyclictest_figures(out, so, period_us, skip_s, t_ct0)
    lat, cy = out["lateness_us"], out["cyclictest_us"]
    out["ratio_p99_vs_cyclictest"] = lat["p99"] / cy["p99"] if lat["p99"] is not None and cy["p99"] else None
    return out


def _watch_selection(d, sel: SelectionLog, active: bool) -> None:
    """Active: `sel` logs each selection's submission and take; inactive: the selection disabled (the worker
    process stays)."""
    if active:
        d.selector.on_submit.append(sel.submitted)
        d.selector.on_take.append(sel.taken)
    else:
        d.selector.paused = True


def _stop_rig(d, th, plant, load, bus) -> None:
    """The run's parts stopped in order: the selection load, the daemon's loop (joined, bounded), the daemon,
    the plant's process, the bus (a part not started yet is None)."""
    if load is not None:
        load.close()
    d.request_shutdown()
    if th is not None:
        th.join(timeout=10.0)
    d.close()
    if plant is not None:
        plant.close()
    bus.shutdown()


def _start_paper(d, timeout_s: float = 15.0) -> None:
    """Wait (at most timeout_s) for the plant's first pose and fault-free feedback, then start the paper
    trajectory; RuntimeError naming why when the daemon is not RUNNING."""
    t_end = time.monotonic() + timeout_s
    while d.pose_seq is None or d.reading is None or d.reading.faults:
        if time.monotonic() > t_end:
            raise RuntimeError(f"no pose/feedback from the plant (faults {d.reading.faults if d.reading else None})")
        time.sleep(0.05)
    d.handle_command("trajectory", b'{"type":"paper"}', timeout=2.0)
    rep = json.loads(d.handle_command("start", b"{}", timeout=2.0))
    if d.state != "RUNNING":
        raise RuntimeError(f"daemon not RUNNING after start: {d.state} ({rep}; {d.stop_reason or d.fault_reason})")


def _counters(d) -> dict:
    """The daemon's counters a run reports as their change over the window (in the report's order)."""
    return {"ticks": d.loop.ticks, "overruns": d.loop.overruns, "skipped": d.loop.skipped,
            "selections": d.sel_count, "selection_late": d.sel_late}


def _window_figures(d, hz: float, active: bool, c0: dict, lat_all, t_all, n_skip: int, sel: SelectionLog,
                    placement: dict, cpus: dict) -> dict:
    """The run's figures: the counters' change since c0, the loop's lateness lat_all [us] at its wake-up
    times t_all after the n_skip start-up ticks (and with them), the daemon's own tick statistics, the
    realtime knobs, the thread placement and CPUs, the ticks woken around a selection."""
    st = d.stats
    lat, t = lat_all[n_skip:], t_all[n_skip:]
    return {"active": active, "state": d.state, **{k: v - c0[k] for k, v in _counters(d).items()},
            "selection_last_ms": d.sel_last_ms, "lateness_us": lat_stats(lat),
            "lateness_us_with_startup": lat_stats(lat_all),
            "tick_us": {k: st["tick_us"][k] for k in ("p50", "p99", "max")},
            "pose_to_can_us": {k: st["pose_to_can_us"][k] for k in ("p50", "p99", "max", "n")},
            "realtime": {r["knob"]: r["detail"] if r["applied"] else f"NOT applied: {r['detail']}"
                         for r in d.realtime_report if r["requested"]},
            "placement": placement, **cpus,
            "in_selection": in_selection(lat, t, 1.0 / hz, sel.submitted_at, sel.took, sel.taken_at)}


def _cyclictest_figures(out: dict, so: str, period_us: int, skip_s: float, t_ct0) -> None:
    """cyclictest's latencies over the same window as the loop's (and, in a load run, in the loaded and the
    idle blocks: its wake-up times, the deadlines it skipped after a stall accounted for), into `out`."""
    out["cyclictest_us"] = lat_stats(cyclictest.parse_verbose(so, period_us, skip_s))
    if "load" in out:
        idx, lat_c = cyclictest.parse_verbose(so, period_us, 0.0, with_index=True)
        keep = idx >= int(round(skip_s * 1e6 / period_us))
        t_c = cyclictest.wake_times(lat_c, t_ct0, period_us)
        out["load"]["cyclictest"] = on_off(lat_c[keep], t_c[keep], out["load"]["blocks"])
        del out["load"]["blocks"]
    out["cyclictest_us_with_startup"] = lat_stats(cyclictest.parse_verbose(so, period_us, 0.0))


def _bench_loop(quick: bool, pairs_override: int | None = None, run=None, fd: bool | None = False) -> dict:
    """Loop lateness of the running daemon at 100 and 500 Hz beside cyclictest: inactive/active pairs of
    short runs per rate, alternating in ABBA order (inactive-active, active-inactive, ...) so that a drift
    of the host's load falls on both conditions alike, added until the sequential rule decides both loop
    checks or the maximum is reached; every run measures the loop and cyclictest over the same window,
    after its start-up second. `run(hz, active, seconds[, load_block_s=][, fd=])`: run_daemon unless given.
    A run whose daemon does not reach RUNNING, or leaves it inside the window (its ticks then measure a
    stopped robot, and an active run no selection), is listed in failed_runs and run again (RUN_TRIES)."""
    run = run or run_daemon
    failed: list[dict] = []
    protocol = {hz: protocol_for(hz) if fd is None else bool(fd) for hz in (100, 500)}

    def attempt(hz, active, secs, **kw):
        for k in range(RUN_TRIES):
            try:
                r = run(hz, active, secs, fd=protocol[hz], **kw)
            except RuntimeError as e:  # reported; the pair goes on with a fresh run
                failed.append({"hz": hz, "active": active, "error": str(e)})
                if k == RUN_TRIES - 1:
                    raise
                continue
            if r.get("state", "RUNNING") == "RUNNING":
                return r
            failed.append({"hz": hz, "active": active, "error": f"left RUNNING in the window: {r['state']} "
                                                               f"({r.get('stop_reason')})"})
            if k == RUN_TRIES - 1:
                raise RuntimeError(f"{hz} Hz: {RUN_TRIES} runs in a row left RUNNING ({r.get('stop_reason')})")
    seconds = LOOP_SECONDS_QUICK if quick else LOOP_SECONDS
    hi = pairs_override or (LOOP_PAIRS_QUICK if quick else MAX_PAIRS)
    lo = min(hi, LOOP_PAIRS_QUICK if quick else MIN_PAIRS)
    out = {"method": {"pairs": f"{lo}..{hi}", "min_pairs": lo, "max_pairs": hi, "seconds_per_run": seconds,
                      "skip_s": LOOP_SKIP_S, "order": "ABBA", "priority": LOOP_PRIORITY,
                      "can_protocol": {f"{hz}hz": 2 if v else 1 for hz, v in protocol.items()}}}
    for hz in (100, 500):
        seq = Sequential(min_pairs=lo, max_pairs=hi)
        runs = run_sequential(lambda active: attempt(hz, active, seconds), seq)
        out[f"{hz}hz"] = {"runs": runs, **summarize_loop(runs), "sequential": seq.result(), "pairs_run": len(runs) // 2}
        # the worker's load alone, within one run: back-to-back selections in random blocks vs idle blocks
        lr = attempt(hz, False, LOAD_SECONDS_QUICK if quick else LOAD_SECONDS, load_block_s=LOAD_BLOCK_S)
        out[f"{hz}hz"]["load"] = lr.get("load")
        out[f"{hz}hz"]["load_run"] = {k: v for k, v in lr.items() if k != "load"}
    out["method"]["load"] = {"seconds": LOAD_SECONDS_QUICK if quick else LOAD_SECONDS, "block_s": LOAD_BLOCK_S}
    out["failed_runs"] = failed
    return out

