"""Does the daemon's tick cost depend on what happens between two ticks? (docs/performance.md, "The 100 Hz tick")

The daemon's whole tick in lock-step against the protocol's stand-in nodes on a python-can virtual bus (paper-n8,
RUNNING, inline selector, as `amrd.bench.tick.daemon_tick_rig`), with a gap before each tick filled in one of
several ways, the variants interleaved in blocks of 40 ticks; printed: the loop thread's CPU time per phase
(the daemon's own split, amrd.runtime.ticksplit), p50 over the ticks, µs.

  none         no gap (ticks back to back)
  spin X ms    the thread busy-waits X ms (it never leaves the CPU: with --fifo nothing else of this VM runs there)
  sleep X ms   time.sleep(X) (the CPU may idle or run other work)
  sleep+qos0   the same with a PM QoS CPU latency request of 0 µs held (/dev/cpu_dma_latency: the CPUs never halt)
  touch N MB   no gap, but N MB of memory written first (4 MB: more than L2; 96 MB: more than this host's L3)

    python scripts/cold_tick.py [--hz 100] [--fd] [--fifo] [--rounds 8]

--fifo: SCHED_FIFO 80 on the first CPU (root). Each round is 40 ticks of each variant.
"""
from __future__ import annotations

import argparse
import os
import struct
import sys
import time

import numpy as np


def gap_variants(hz: float) -> dict:
    """name -> the callable that fills the gap before a tick (the module docstring's list)."""
    big, mid = np.zeros(96 << 20, dtype=np.uint8), np.zeros(4 << 20, dtype=np.uint8)

    def spin(s):
        end = time.perf_counter() + s
        while time.perf_counter() < end:
            pass

    period = 1.0 / hz
    return {
        "none": lambda: None,
        f"spin {0.17 * period * 1e3:.1f} ms": lambda: spin(0.17 * period),
        f"spin {0.9 * period * 1e3:.1f} ms": lambda: spin(0.9 * period),
        f"sleep {0.9 * period * 1e3:.1f} ms": lambda: time.sleep(0.9 * period),
        f"sleep+qos0 {0.9 * period * 1e3:.1f} ms": lambda: time.sleep(0.9 * period),
        "touch 4 MB": lambda: np.add(mid, 1, out=mid),
        "touch 96 MB": lambda: np.add(big, 1, out=big),
    }


def pm_qos_zero():
    """The file descriptor of a held PM QoS request of 0 us, or None (printed why)."""
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_RDWR)
        os.write(fd, struct.pack("i", 0))
        return fd
    except OSError as e:
        print(f"PM QoS request not made: {e}", file=sys.stderr)
        return None


def measure(d, step, variants: dict, rounds: int) -> dict:
    """name -> list of (40, phases + 1) arrays of the loop thread's CPU per phase and per tick [us]."""
    rows = {k: [] for k in variants}
    for _ in range(rounds):
        for name, gap in variants.items():
            qos = pm_qos_zero() if name.startswith("sleep+qos0") else None
            d.split.clear()
            for _ in range(40):
                gap()
                step()
            if qos is not None:
                os.close(qos)
            dd = d.split.durations()
            rows[name].append(np.column_stack([dd["cpu"], dd["tick_cpu"]]))
        if d.state != "RUNNING":
            print(f"rig left RUNNING: {d.state} {d.stop_reason or d.fault_reason}", file=sys.stderr)
            break
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hz", type=float, default=100.0)
    ap.add_argument("--fd", action="store_true")
    ap.add_argument("--fifo", action="store_true")
    ap.add_argument("--rounds", type=int, default=8)
    a = ap.parse_args(argv)

    from amrd.bench.tick import lockstep_rig
    from amrd.runtime.ticksplit import PHASES

    cpu0 = sorted(os.sched_getaffinity(0))[0]
    os.sched_setaffinity(0, {cpu0})
    if a.fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    variants = gap_variants(a.hz)
    try:
        with lockstep_rig(a.hz, f"cold-tick-{os.getpid()}", fd=a.fd, table=None) as (d, step):
            rows = measure(d, step, variants, a.rounds)
    except RuntimeError as e:
        print(e, file=sys.stderr)
        return 1
    print(f"paper-n8 {a.hz:g} Hz {'FD' if a.fd else 'classic'}, lock-step, {'SCHED_FIFO 80' if a.fifo else 'SCHED_OTHER'} "
          f"on CPU {cpu0}: the loop thread's CPU per phase, p50 [us]")
    print(f"  {'gap before each tick':22s} " + " ".join(f"{p:>9s}" for p in (*PHASES, "tick")) + "   ticks")
    for name, arrs in rows.items():
        x = np.concatenate(arrs) if arrs else np.zeros((0, len(PHASES) + 1))
        med = np.median(x, axis=0) if len(x) else [float("nan")] * (len(PHASES) + 1)
        print(f"  {name:22s} " + " ".join(f"{v:9.0f}" for v in med) + f"   {len(x)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
