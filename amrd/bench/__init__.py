"""`amrd bench [--json] [--quick] [--skip-loop] [--only-loop] [--loop-pairs N] [--can-fd | --can-classic]
[--skip-robot] [--robot-seconds S]`:
performance figures and ratios (docs/performance.md). The loop part's daemon and stand-in nodes speak, per
rate, the protocol that carries the rate on a real bus (classic at 100 Hz, CAN FD at 500 Hz);
`--can-fd` / `--can-classic` force one protocol at every rate. The compute parts do not depend on it.

One-core figures: the bench re-executes itself with OMP/OPENBLAS/MKL threads = 1 and pins itself to
one CPU for the compute parts. Every figure is a median over repeated runs; the machine is a noisy
VM, so judge the ratios measured in one run. Every loop is bounded.

  tick.py        the control update and the daemon's whole tick
  selection.py   mode selection: time, agreement with a fine-step reference, beam search
  loop.py        the daemon's loop running, beside cyclictest (through the loop's and selector's observers)
  robot.py       the whole tick in real time against the HIL's nodes in their own process, per configuration
  rx.py / tx.py  a tick's CAN receive / send CPU; selwire.py: the selection worker's messages' CPU on the loop
  loop_stats.py  the loop runs' statistics (pure)
  sequential.py  the loop checks' verdicts: pairs added until the bootstrap interval decides (pure)
  report.py      the checks against TARGETS and the text report
"""
from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import time

from amrd.bench.common import TARGETS, recorded_states, scaled_build  # noqa: F401  (the bench's public helpers)

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _reexec_single_thread(args) -> int | None:
    if all(os.environ.get(v) == "1" for v in _THREAD_VARS):
        return None
    env = dict(os.environ, **{v: "1" for v in _THREAD_VARS})
    argv = [sys.executable, "-m", "amrd.cli.main", "bench"]
    argv += ["--json"] if args.json else []
    argv += ["--quick"] if args.quick else []
    argv += ["--skip-loop"] if args.skip_loop else []
    argv += ["--only-loop"] if getattr(args, "only_loop", False) else []
    argv += ["--loop-pairs", str(args.loop_pairs)] if getattr(args, "loop_pairs", None) else []
    argv += ["--can-fd"] if getattr(args, "can_fd", False) else []
    argv += ["--can-classic"] if getattr(args, "can_classic", False) else []
    argv += ["--skip-robot"] if getattr(args, "skip_robot", False) else []
    argv += ["--robot-seconds", str(args.robot_seconds)] if getattr(args, "robot_seconds", None) else []
    argv += ["--robot-nodes-anywhere"] if getattr(args, "robot_nodes_anywhere", False) else []
    return subprocess.call(argv, env=env)


def main(args) -> int:
    rc = _reexec_single_thread(args)
    if rc is not None:
        return rc
    only_loop = bool(getattr(args, "only_loop", False))
    if only_loop and args.skip_loop:
        print("amrd bench: --only-loop and --skip-loop exclude each other", file=sys.stderr)
        return 2
    from amrd.bench.common import loop_cpu
    from amrd.bench.loop import bench_loop
    from amrd.runtime.cpucore import isolated_cpus
    from amrd.bench.report import checks, print_report
    from amrd.bench.selection import bench_beam, bench_select
    from amrd.bench.rx import bench_rx
    from amrd.bench.selwire import bench_selwire
    from amrd.bench.tx import bench_tx
    from amrd.bench.tick import bench_daemon_tick, bench_kernel_cost, bench_tick

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    # the compute figures on the control core where the kernel isolates one (the loop's), else on the last CPU
    cpu = (loop_cpu() if isolated_cpus() else cpus[-1]) if cpus else None
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    t0 = time.monotonic()
    fd = True if getattr(args, "can_fd", False) else False if getattr(args, "can_classic", False) else None
    doc = {"threads": 1, "cpu": cpu, "quick": bool(args.quick),
           "can_protocol": {True: 2, False: 1, None: "per rate"}[fd]}
    gc.collect()
    if not only_loop:
        doc["tick_us"] = bench_tick(args.quick)
        doc["kernel_cost"] = bench_kernel_cost()
        doc["daemon_tick_us"] = bench_daemon_tick(args.quick)
        doc["rx_us_per_frame"] = bench_rx(args.quick)
        doc["tx_us_per_tick"] = bench_tx(args.quick)
        doc["selection_wire_us"] = bench_selwire(args.quick)
        doc["select_ms"] = bench_select(args.quick)
        doc["beam"] = bench_beam(args.quick)
    if cpus:
        os.sched_setaffinity(0, set(cpus))
    if args.skip_loop:
        doc["loop"] = {"skipped": "--skip-loop"}
    else:
        doc["loop"] = bench_loop(args.quick, getattr(args, "loop_pairs", None), fd=fd)
    if args.skip_loop or getattr(args, "skip_robot", False):
        doc["robot"] = {"skipped": "--skip-loop" if args.skip_loop else "--skip-robot"}
    else:
        from amrd.bench.robot import ROBOT_SECONDS, bench_robot

        doc["robot"] = bench_robot(getattr(args, "robot_seconds", None) or (3.0 if args.quick else ROBOT_SECONDS),
                                   nodes_apart=not getattr(args, "robot_nodes_anywhere", False))
    lp0 = doc["loop"]
    if "skipped" in lp0:
        doc["pose_to_can_us"] = {"skipped": "needs the loop runs"}
    else:  # the daemon's own figure: pose payload stamp (plant process, zenoh loopback) -> the CAN write using it
        doc["pose_to_can_us"] = {f"{k}_{'active' if r['active'] else 'inactive'}": r["pose_to_can_us"]
                                 for k in ("100hz", "500hz") for r in lp0[k]["runs"][:2]}
    doc["checks"] = checks(doc)
    doc["elapsed_s"] = time.monotonic() - t0
    if args.json:
        print(json.dumps(doc))
        return 0
    print_report(doc)
    return 0
