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
  sleep+warm   sleep, then 0.5 ms before the tick a pure pass of the supervisor on the last tick's inputs (its result
               dropped), then a spin to the same gap: does a warm-up pass just before the deadline make the tick warm?
               (its own CPU printed apart)

    python scripts/cold_tick.py [--hz 100] [--fd] [--fifo] [--rounds 8] [--huge]

--fifo: SCHED_FIFO 80 on the first CPU (root). Each round is 40 ticks of each variant. --huge: once the rig has
run, the process's anonymous memory collapsed into 2 MB pages (madvise MADV_COLLAPSE; process-wide, so compare
alternated runs with and without).
"""
from __future__ import annotations

import argparse
import os
import struct
import sys
import time

import numpy as np


WARM_LEAD_S = 0.5e-3  # the warm-up pass starts this long before the tick
HUGE = 2 << 20


def gap_variants(hz: float, warm=None) -> dict:
    """name -> the callable that fills the gap before a tick (the module docstring's list); warm: the pure pass
    for "sleep+warm" (None: no such variant)."""
    big, mid = np.zeros(96 << 20, dtype=np.uint8), np.zeros(4 << 20, dtype=np.uint8)

    def spin(s):
        end = time.perf_counter() + s
        while time.perf_counter() < end:
            pass

    period = 1.0 / hz

    def sleep_warm():
        t0 = time.perf_counter()
        time.sleep(0.9 * period - WARM_LEAD_S)
        warm()
        spin(t0 + 0.9 * period - time.perf_counter())

    extra = {f"sleep+warm {0.9 * period * 1e3:.1f} ms": sleep_warm} if warm is not None else {}
    return {
        "none": lambda: None,
        f"spin {0.17 * period * 1e3:.1f} ms": lambda: spin(0.17 * period),
        f"spin {0.9 * period * 1e3:.1f} ms": lambda: spin(0.9 * period),
        f"sleep {0.9 * period * 1e3:.1f} ms": lambda: time.sleep(0.9 * period),
        f"sleep+qos0 {0.9 * period * 1e3:.1f} ms": lambda: time.sleep(0.9 * period),
        "touch 4 MB": lambda: np.add(mid, 1, out=mid),
        "touch 96 MB": lambda: np.add(big, 1, out=big),
        **extra,
    }


class WarmPass:
    """The supervisor on the last tick's inputs, its result dropped (the supervisor is pure): records the inputs
    the daemon builds (`supervisor.tick_inputs`) and the pass's own CPU [us]."""

    def __init__(self, d):
        from amrd.control import supervisor as sv
        self.d, self.sv, self.inputs, self.cpu_us = d, sv, None, []
        made = sv.tick_inputs

        def keep(*a, **k):
            self.inputs = made(*a, **k)
            return self.inputs
        sv.tick_inputs = keep

    def __call__(self) -> None:
        if self.inputs is None:
            return
        c = time.thread_time_ns()
        self.sv.supervise(self.d.sup_ctx, self.d.sup, self.inputs)
        self.cpu_us.append((time.thread_time_ns() - c) / 1e3)


def collapse_huge() -> int:
    """The process's private anonymous memory (and its heap) collapsed into 2 MB pages where a whole aligned 2 MB
    fits: madvise(MADV_COLLAPSE) on Linux >= 6.1. -> kB in huge pages after (AnonHugePages, /proc/self/smaps)."""
    import ctypes
    import re
    libc = ctypes.CDLL(None, use_errno=True)
    libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    with open("/proc/self/maps") as f:
        for line in f:
            p = line.split()
            if p[1] != "rw-p" or (len(p) > 5 and p[5] != "[heap]"):
                continue
            lo, hi = (int(x, 16) for x in p[0].split("-"))
            lo2, hi2 = (lo + HUGE - 1) & ~(HUGE - 1), hi & ~(HUGE - 1)
            if hi2 > lo2:
                libc.madvise(lo2, hi2 - lo2, 25)  # MADV_COLLAPSE
    with open("/proc/self/smaps") as f:
        return sum(int(x) for x in re.findall(r"AnonHugePages:\s+(\d+)", f.read()))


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
    ap.add_argument("--huge", action="store_true")
    a = ap.parse_args(argv)

    from amrd.bench.tick import lockstep_rig
    from amrd.runtime.ticksplit import PHASES

    cpu0 = sorted(os.sched_getaffinity(0))[0]
    os.sched_setaffinity(0, {cpu0})
    if a.fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    try:
        with lockstep_rig(a.hz, f"cold-tick-{os.getpid()}", fd=a.fd, table=None) as (d, step):
            warm = WarmPass(d)
            for _ in range(50):
                step()
            if a.huge:
                print(f"anonymous memory in 2 MB pages: {collapse_huge()} kB")
            rows = measure(d, step, gap_variants(a.hz, warm), a.rounds)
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
    if warm.cpu_us:
        print(f"  the warm-up pass itself: {np.median(warm.cpu_us):.0f} us of CPU p50 ({len(warm.cpu_us)} passes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
