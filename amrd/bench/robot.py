"""The tick the robot gets (`robot`): the daemon's whole tick, with its split, in real time against the HIL's
virtual nodes and plant in a process of their own (`amr-hil run --clock realtime --nodes process --json`, run
as a program: the bench does not import the HIL), per configuration:

  n8  100 Hz  classic CAN, one bus
  n8  500 Hz  CAN FD, one bus
  n8  1 kHz   CAN FD, two buses (nodes 1-4 / 5-8)
  n16 500 Hz  CAN FD, two buses (nodes 1-8 / 9-16)

Each is one run of `seconds` of motion (the paper scenario; reduced mode table, the build's default: the
selection worker's effect is the loop part's sequential check) with the control thread SCHED_FIFO
LOOP_PRIORITY on the first CPU (the first isolated one where the kernel isolates CPUs: the robot computer's
control core, `loop_cpu`) and the selection worker on the last other CPU at nice +10. The nodes' and the mocap's
processes run on that last CPU too (`amr-hil run --child-cpus`, `nodes_apart=True`, the default): on the robot the
nodes are microcontrollers of their own, and a plant stepping on the loop's core evicts its caches between two
ticks; `nodes_apart=False` lets the scheduler put them anywhere (the row then says "nodes anywhere"). Reported per row: the whole
tick (`tick_us`: the daemon's tick from its first to its last line, read / supervise / write / publish, wall
and the loop thread's CPU time) as p50 / p99 / max and p99 as a share of the period; the periods missed
(overruns + skipped deadlines) as a fraction of the periods of the run; the wake-up lateness; cyclictest in the
same run (the HIL's, SCHED_OTHER, every CPU); the CPU share of one core of the daemon's threads, of the rig's
threads in the same process and of the selection worker, and the process's RSS. What it leaves out: the
compute-only figures are `tick_us` / `daemon_tick_us` of the bench's first part; the time from a pose to its
CAN write is `pose_to_can_us`.
"""
from __future__ import annotations

import copy
import importlib.util
import json
import os
import subprocess
import sys
import tempfile

from amrd.bench.loop import LOOP_PRIORITY
from amrd.bench.coldcache import cold_cache, cold_cache_text
from amrd.bench.common import loop_cpu, other_cpus, scaled_build
from amrd.build.config import load_build
from amrd.runtime import cpucore, interpreter, tail, ticksplit

ROBOT_SECONDS = 10.0  # seconds of motion per row (--robot-seconds: e.g. 60 for the long rows)
TIMEOUT_PAD_S = 240.0  # start-up and teardown of a run (imports, zenoh, the children) on a loaded VM

#: the targets: whole tick p99 as a share of the period, periods missed as a share of the periods
TICK_P99_SHARE = {100: 0.05, 500: 0.25, 1000: 0.25}
MISSED_MAX = 0.001


def two_buses(n: int) -> list[dict]:
    h = n // 2
    return [{"channel": "can0", "nodes": list(range(1, h + 1))}, {"channel": "can1", "nodes": list(range(h + 1, n + 1))}]


ROWS = (("n8_100hz_classic", 8, 100, False, None), ("n8_500hz_fd", 8, 500, True, None),
        ("n8_1khz_fd_2bus", 8, 1000, True, two_buses(8)), ("n16_500hz_fd_2bus", 16, 500, True, two_buses(16)))


def row_build(n: int, hz: float, fd: bool, buses, realtime: dict | None = None) -> dict:
    """paper-n8 (or its n-axis scaling) at `hz` on classic / FD CAN, one or two buses, with the loop's placement
    (and `realtime`'s knobs over it: an A/B of one knob)."""

    b = load_build("paper-n8") if n == 8 else scaled_build(n)
    d = copy.deepcopy(b.raw)
    d["name"] = f"bench-n{n}-{int(hz)}hz"
    d["control"]["rate_hz"] = float(hz)
    d["can"]["fd"] = bool(fd)
    d["can"]["buses"] = buses
    if n > 10:
        d.setdefault("selection", {})["strategy"] = "beam"
    loop = loop_cpu()
    d["realtime"] = {**d.get("realtime", {}), "sched_fifo_priority": LOOP_PRIORITY, "cpu_affinity": [loop],
                     "helper_cpus": "loop", "selection_cpu": [other_cpus(loop)[-1]], "selection_nice": 10,
                     "freeze_gc": True,
                     "lock_memory": True,  # as the service's build (systemd/amrd.yaml) runs it
                     **(realtime or {})}
    return d


def nodes_cpus(nodes_apart: bool) -> list[int]:
    """The CPUs of the HIL's node and mocap processes: the last CPU but the loop's when apart (and the host has
    one), else []."""
    loop = loop_cpu()
    rest = other_cpus(loop)
    return [rest[-1]] if nodes_apart and rest != [loop] else []


def run_row(name: str, n: int, hz: float, fd: bool, buses, seconds: float, nodes_apart: bool = True,
            realtime: dict | None = None) -> dict:
    import yaml

    with tempfile.TemporaryDirectory(prefix="amrd-bench-robot-") as tmp:
        path = os.path.join(tmp, f"{name}.yaml")
        with open(path, "w") as f:
            yaml.safe_dump(row_build(n, hz, fd, buses, realtime), f)
        argv = [sys.executable, "-m", "hil.cli", "run", "--clock", "realtime", "--nodes", "process", "--build", path,
                "--duration", f"{seconds:g}", "--json"] + (["--can-fd"] if fd else [])
        placed = nodes_cpus(nodes_apart)
        if placed:
            argv += ["--child-cpus", ",".join(map(str, placed))]
        env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                                 "MKL_NUM_THREADS")}
        env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        try:
            r = subprocess.run(argv, capture_output=True, text=True, timeout=seconds + TIMEOUT_PAD_S, env=env)
        except subprocess.TimeoutExpired:
            return {"error": f"no result within {seconds + TIMEOUT_PAD_S:g} s"}
    if r.returncode not in (0, 1) or not r.stdout.strip():
        tail = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"error": f"amr-hil exited {r.returncode}: {tail}"}
    out = summarize(json.loads(r.stdout.strip().splitlines()[-1]), hz)
    out["nodes_cpus"] = placed
    return out


def summarize(m: dict, hz: float) -> dict:
    """The figures of one HIL run's metrics (`m`) that the row reports."""
    period_us = 1e6 / hz
    periods = m["ticks"] + m.get("skipped", 0)
    missed = m["overruns"] + m.get("skipped", 0)
    tk = m["tick_us"]
    out = {
        "rate_hz": hz, "period_us": period_us, "final_state": m["final_state"],
        "trips": [(t.get("t_s"), t.get("cause")) for t in m.get("trips", [])],
        "ticks": m["ticks"], "overruns": m["overruns"], "skipped": m.get("skipped", 0),
        "missed_fraction": missed / periods if periods else 0.0,
        "tick_us": tk, "tick_p99_share": tk["p99"] / period_us,
        "tick_split_us": m.get("tick_split_us"),
        "lateness_us": m["lateness_us"], "pose_to_can_us": m.get("pose_to_can_us"),
        "cyclictest_us": m.get("cyclictest_us") or {"error": m.get("cyclictest_error", "not run")},
        "cpu": m.get("cpu"),
        "missed": m.get("missed"),  # every missed period: late wake-up (host or process) or long tick (phase)
        "periods": periods,
    }
    share = TICK_P99_SHARE.get(int(hz))
    if share is not None:
        out["targets"] = {"tick_p99_share_max": share, "missed_fraction_max": MISSED_MAX,
                          "tick_p99_ok": out["tick_p99_share"] <= share,
                          "missed_ok": out["missed_fraction"] <= MISSED_MAX}
    return out


def control_core(cpu: int, root: str = "/", dma_latency_us: int | None = None) -> dict:
    """What the robot computer gives the loop's CPU (amrd.runtime.cpucore): {"cpu", "facts", "lacks", "text"},
    text "CPU 0: shares its core (not isolated; ...)" or, when it lacks nothing, cpucore.describe's line."""
    facts = cpucore.read_facts([cpu], root)
    short = [what for what, _ in cpucore.shortfalls(facts, [cpu], dma_latency_us)]
    text = f"CPU {cpu}: shares its core ({'; '.join(short)})" if short else cpucore.describe(facts, [cpu])
    return {"cpu": cpu, "facts": facts, "lacks": cpucore.lacks(facts, [cpu], dma_latency_us), "text": text}


def bench_robot(seconds: float = ROBOT_SECONDS, rows=None, nodes_apart: bool = True) -> dict:
    if importlib.util.find_spec("hil") is None:  # the nodes' side is the HIL's; run as a program, not imported
        return {"skipped": "the HIL package is not installed"}
    out = {"seconds": seconds, "rows": {}, "loop_cpu": loop_cpu(),
           "nodes_cpus": nodes_cpus(nodes_apart),
           # the rows run on this interpreter (sys.executable): its build moves every phase of the tick
           "interpreter": {**interpreter.report(), "speed_us": round(interpreter.speed_us(), 0)}}
    # the core the rows' loop is pinned to: its own (isolated) or shared with the rest of the host
    out["control_core"] = control_core(out["loop_cpu"])
    # what the host's caches do to a fixed piece of the tick between two ticks, before and after the rows
    out["cold_cache"] = {"before": cold_cache(out["loop_cpu"])}
    for name, n, hz, fd, buses in rows or ROWS:
        out["rows"][name] = run_row(name, n, hz, fd, buses, seconds, nodes_apart)
    out["cold_cache"]["after"] = cold_cache(out["loop_cpu"])
    return out


def trips_text(trips) -> str:
    """' after trips at 12.3 s (host_stall), ...': what stopped a row that did not end RUNNING, as the run's
    attribution names it (a stall that cyclictest saw too is the host's, not the loop's)."""
    if not trips:
        return ""
    return " after trips at " + ", ".join(
        f"{t:.1f} s ({cause or 'unattributed'})" if isinstance(t, (int, float)) else f"? ({cause or 'unattributed'})"
        for t, cause in trips)


def print_robot(rb: dict) -> None:
    if "skipped" in rb:
        print(f"  robot tick: skipped ({rb['skipped']})")
        return
    placed = rb.get("nodes_cpus")
    where = (f"nodes and mocap on CPU {','.join(map(str, placed))}, loop on CPU {rb.get('loop_cpu')}" if placed
             else "nodes and mocap anywhere")
    print(f"  robot tick (the WHOLE tick in real time vs the HIL's nodes in their own process ({where}), "
          f"{rb['seconds']:g} s of motion per row; the compute-only tick is tick_us / daemon_tick_us above)")
    ip = rb.get("interpreter")
    if ip:
        print(f"    on {ip['executable']} {ip['version']} ({ip['build']}; a fixed Python workload "
              f"{ip['speed_us']:.0f} us, interpreter.speed_us){': ' + ip['note'] if ip['note'] else ''}")
    core = rb.get("control_core")
    if core:
        print(f"    loop {core['text']}" + (": the targets assume an isolated core" if core["lacks"] else ""))
    cc = rb.get("cold_cache") or {}
    for when in ("before", "after"):
        if when in cc:
            print(f"    host caches {when} the rows (amrd.bench.coldcache: a fixed call back to back, and after the "
                  f"loop's idle time on CPU {cc[when]['cpu']}; cyclictest does not see this):")
            for line in cold_cache_text(cc[when]):
                print("      " + line)
    for name, r in rb["rows"].items():
        if "error" in r:
            print(f"    {name:20s} error: {r['error']}")
            continue
        tk, ct, t = r["tick_us"], r["cyclictest_us"], r.get("targets", {})
        cts = (f"cyclictest p99 {ct['p99']:.0f} max {ct['max']:.0f} us (p99 {100 * ct['p99'] / r['period_us']:.0f} % of "
               f"the period: the host's own wake-up)" if "p99" in ct else f"cyclictest: {ct['error']}")
        print(f"    {name:20s} tick p50 {tk['p50']:7.0f} p99 {tk['p99']:7.0f} max {tk['max']:8.0f} us = p99 "
              f"{100 * r['tick_p99_share']:5.1f} % of the period (<= {100 * t.get('tick_p99_share_max', 0):.0f} %: "
              f"{'PASS' if t.get('tick_p99_ok') else 'FAIL'}); missed {100 * r['missed_fraction']:.2f} % "
              f"({r['overruns']} overruns + {r['skipped']} skipped; <= 0.1 %: {'PASS' if t.get('missed_ok') else 'FAIL'});"
              f" {cts}; {r['final_state']}{trips_text(r.get('trips'))}")
        sp = r.get("tick_split_us")
        if sp:
            print("      split wall p50/p99 (cpu p50/p99) us: " + ", ".join(
                f"{k} {sp[k]['wall']['p50']:.0f}/{sp[k]['wall']['p99']:.0f} ({sp[k]['cpu']['p50']:.0f}/"
                f"{sp[k]['cpu']['p99']:.0f})" for k in ("read", "supervise", "write", "publish", "tick")))
            if sp.get("kinds"):
                print("      " + ticksplit.kinds_text(sp["kinds"]))
        ms = r.get("missed")
        if ms:
            print("      " + tail.summary(ms, r.get("periods", 0)))
            for e in sorted(ms["entries"], key=lambda e: -e["missed"])[:3]:
                print("        " + tail.entry_text(e))
        c = r.get("cpu")
        if c:
            print(f"      CPU of one core: daemon threads {c['daemon_pct']:.1f} %, rig threads {c['rig_pct']:.1f} %, "
                  f"selection worker {c.get('selection_worker_pct', 0.0):.1f} % (apart); RSS {c['rss_kb'] / 1024:.0f} MB "
                  f"(the HIL's process: daemon + rig)")
            th = c.get("threads_pct") or {}
            if th:  # where the daemon's share goes: its busiest threads (zenoh's runtime threads by their OS names)
                top = sorted(th.items(), key=lambda kv: -kv[1])[:8]
                print("        busiest threads (% of one core): " + ", ".join(f"{k} {v:.1f}" for k, v in top))
