"""The host's caches between two ticks (`cold_cache`): what one fixed piece of the tick's own work costs run
back to back, and run after the loop's idle time (one period of sleep) on the loop's CPU.

Why: cyclictest measures when the host wakes the loop, not what the loop finds when it wakes. On a shared VM
the other tenants of the physical machine evict the caches (the L1 / L2 of the core the vCPU runs on and the
L3 it shares) while the loop sleeps, so every tick starts cold: its code, the interpreter's, its objects and
arrays are read again from memory. A tick's cost at 100 Hz is mostly this on such a host, and it shrinks with
the period (less time to evict); a robot computer whose loop has a core of its own pays little of it.

Probes, each one fixed call on fixed inputs (paper-n8):
  step   the compute-only tick, control_step(..., margin=True) for one pose in one mode (bench_tick's call;
         the compiled kernel and its Python wrapper)
  numpy  one small ufunc call, np.add of two 3-vectors (the least a tick's numpy call touches)

For each probe: `warm`, the call right after the same call (p50 / p99 of `reps`), and per period (1, 2, 10 ms:
the 1 kHz, 500 Hz and 100 Hz rows) `sleep` (time.sleep(period), then the call: what a tick finds) and, for the
longest period, `spin` (the thread busy on a clock loop for the period, never idle, then the call: the
eviction is the other tenants', not the vCPU's idle state, where spin is as cold as sleep). The samples of the
ways are alternated in blocks, so every way sees the same minutes of the host. `cold / warm` is p50 / p50.

What it covers: the probes' own calls on the loop's CPU, pinned, SCHED_OTHER, outside any daemon (the figures
say what the host does to a fixed footprint; the tick's footprint is larger). Bounded: about
2 probes x reps x (the periods + the spin) seconds, 7 s at the default.
"""
from __future__ import annotations

import os
import time

import numpy as np

PERIODS_S = (0.001, 0.002, 0.010)
REPS = 150  # samples per way (split into BLOCKS alternated blocks)
BLOCKS = 5


def _probes():
    """name -> a call of fixed inputs (the compiled step warmed up: compiled and its constants made)."""
    from amrd.build.config import load_build
    from amrd.control.step import control_step
    from amrd.control.trajectory import paper_trajectory
    from amrd.model.modes import mode_table

    b = load_build("paper-n8")
    rows = mode_table(b, "reduced").rows[3]  # two adjacent axes lifted (bench_tick's mode)
    phi = 0.25 * np.sin(np.arange(b.n) * 0.9)
    w = np.array([0.05, 0.0, np.pi])
    wd, wdd = paper_trajectory()(5.3)
    obs = np.array([[-0.3, -0.047]])
    x = np.zeros(3)
    probes = {"step": lambda: control_step(b, "smooth", 5.3, 5.0, w, phi, rows, wd, wdd, obs, margin=True),
              "numpy": lambda: np.add(x, x)}
    for f in probes.values():
        for _ in range(50):
            f()
    return probes


def _spin(seconds: float) -> None:
    clock = time.perf_counter
    end = clock() + seconds
    while clock() < end:
        pass


def _sample(f, before, n: int) -> list:
    pc = time.perf_counter_ns
    out = []
    for _ in range(n):
        before()
        t0 = pc()
        f()
        out.append(pc() - t0)
    return out


def cold_cache(cpu: int | None = None, reps: int = REPS, periods=PERIODS_S, probes=None) -> dict:
    """{probe: {"warm": {p50, p99}, "sleep_<ms>ms": {p50, p99, cold_over_warm}, "spin_<ms>ms": ...}} [us],
    measured on `cpu` (None: the first CPU this process may use; the affinity is restored after). `probes`:
    {name: call} instead of the tick's (tests)."""
    keep = os.sched_getaffinity(0)
    cpu = sorted(keep)[0] if cpu is None else cpu
    os.sched_setaffinity(0, {cpu})
    try:
        probes = _probes() if probes is None else probes
        longest = max(periods)
        ways = {"warm": lambda: None}
        for p in periods:
            ways[f"sleep_{p * 1e3:g}ms"] = (lambda p=p: time.sleep(p))
        ways[f"spin_{longest * 1e3:g}ms"] = lambda: _spin(longest)
        got = {name: {w: [] for w in ways} for name in probes}
        per = max(1, int(reps) // BLOCKS)
        for _ in range(BLOCKS):
            for name, f in probes.items():
                for w, before in ways.items():
                    got[name][w] += _sample(f, before, per)
    finally:
        os.sched_setaffinity(0, keep)
    out = {"cpu": cpu, "samples": per * BLOCKS}
    for name, by_way in got.items():
        warm = float(np.percentile(by_way["warm"], 50)) / 1e3
        res = {}
        for w, ts in by_way.items():
            a = np.asarray(ts, dtype=float) / 1e3
            res[w] = {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))}
            if w != "warm":
                res[w]["cold_over_warm"] = res[w]["p50"] / warm if warm > 0 else float("nan")
        out[name] = res
    return out


def cold_cache_text(cc: dict) -> list[str]:
    """The lines `amrd bench` prints for cold_cache()'s result."""
    lines = []
    for name, r in cc.items():
        if not isinstance(r, dict):
            continue
        cold = ", ".join(f"{w.replace('_', ' ')} {v['p50']:.0f} (x{v['cold_over_warm']:.0f})"
                         for w, v in r.items() if w != "warm")
        lines.append(f"{name:5s} warm p50 {r['warm']['p50']:.1f} us; after {cold}")
    return lines
