"""What the bench's parts share: the targets, the scaled builds, the recorded selection inputs, statistics."""
from __future__ import annotations

import copy
import os

from amrd.build.config import load_build, parse_build
from amrd.runtime import cpucore
from amrd.sim.simulate import simulate

def loop_cpu(root: str = "/") -> int:
    """The benches' control thread's CPU: the first CPU the kernel isolates (the robot computer's control core, which
    a process does not inherit but may take: realtime.cpu_affinity), else the first this process may use."""
    iso = cpucore.isolated_cpus(root)
    return iso[0] if iso else sorted(os.sched_getaffinity(0))[0]


def other_cpus(loop: int) -> list[int]:
    """This process's CPUs other than the loop's (the selection worker's and the nodes'); [loop] on one CPU."""
    return sorted(set(os.sched_getaffinity(0)) - {loop}) or [loop]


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


def scaled_build(n: int):
    """paper-n8's document with n axes, one active wheel per axis on alternating sides (l_w = +-0.052)."""

    d = copy.deepcopy(load_build("paper-n8").raw)
    d["name"] = f"paper-n{n}"
    d["geometry"]["n"] = n
    d["geometry"]["active_wheels"] = [{"axis": i + 1, "l_w": 0.052 * (-1) ** i} for i in range(n)]
    d["can"]["node_ids"] = None
    d["modes"]["reduced"] = None
    return parse_build(d)


def recorded_states(build, controllers=("smooth", "previous"), duration=25.0, modes="full"):
    """The fixed set of recorded selection inputs: the paper scenario (amrd.sim.simulate, deterministic), one state
    per switching time, for each controller. -> list of (controller, Prediction, current lifted)."""

    out = []
    for c in controllers:
        rec = []
        simulate(build, controller=c, modes=modes, duration=duration, record=rec)
        out += [(c, p, cur) for p, cur in rec]
    return out


def pct(x, q) -> float:
    import numpy as np

    return float(np.percentile(np.asarray(x, dtype=float), q))


def med(x) -> float:
    import numpy as np

    return float(np.median(np.asarray(x, dtype=float)))


def lat_stats(us) -> dict:
    """{p50, p99, max, n} of latencies [us]; None figures when there is none."""
    if len(us) == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": pct(us, 50), "p99": pct(us, 99), "max": float(max(us)), "n": int(len(us))}


def spread(x) -> dict:
    """Median, min, max and the values of the figures that are not None."""
    x = [v for v in x if v is not None]
    if not x:
        return {"median": None, "min": None, "max": None, "values": []}
    return {"median": med(x), "min": float(min(x)), "max": float(max(x)), "values": [float(v) for v in x]}
