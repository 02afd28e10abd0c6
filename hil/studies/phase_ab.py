"""Pose->CAN with and without the phase lock, in one real-time HIL run (the pose-to-CAN latency).

    PYTHONPATH=. python -m hil.studies.phase_ab [--nodes process|thread] [--blocks 8] [--block-s 5] [--settle-s 1]
                                        [--seed 0] [--build NAME|FILE] [--child-priority N] [--json]

Why one run: the load of a shared VM drifts from minute to minute; alternating the two conditions within one
run (ABBA order: on-off, off-on, ...) makes the drift fall on both alike.

"Without" is the loop at a fixed phase: with the mocap and the loop at the same rate, the wait of a pose
for the next tick is fixed within a run, and set by when each started; over runs it is uniform over the
period. So every "off" block pins the tick to its own phase, the phases of the off blocks stratified over
[0, period) (shuffled, seeded): their pooled figures are those of the population of unlocked runs. "On"
blocks let the lock follow the poses. Both move the phase by the same bounded steps; each block's first
`settle_s` (the phase moving) are left out of its figures.

Per condition: pose->CAN p50/p99 (the daemon's ring, wall time from the capture stamp to the CAN write),
loop lateness p50/p99/max; and the decision: keep the lock on by default only if it halves pose->CAN p50
without raising lateness p99.
"""
from __future__ import annotations

import argparse
import json
import random
import sys
import threading
import time

import numpy as np

from amrd.build.schema import ConfigError

from hil.run.runner import HilError, HilRun, RunOptions

START_TIMEOUT_S = 60.0


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else 0.0


def _summary(pose_s: list, late_s: list) -> dict:
    p = np.concatenate(pose_s) * 1e6 if pose_s else np.zeros(0)
    la = np.concatenate(late_s) * 1e6 if late_s else np.zeros(0)
    return {"pose_to_can_us": {"p50": _pct(p, 50), "p99": _pct(p, 99), "n": int(p.size)},
            "lateness_us": {"p50": _pct(la, 50), "p99": _pct(la, 99), "max": float(la.max()) if la.size else 0.0,
                            "n": int(la.size)}}


def run_ab(nodes: str = "process", blocks: int = 8, block_s: float = 5.0, settle_s: float = 1.0, seed: int = 0,
           scenario: str = "paper", build: str | None = None, child_priority: int = 0) -> dict:
    """`blocks` on and `blocks` off blocks of block_s seconds each, in ABBA order, in one run."""
    if blocks < 1 or block_s <= settle_s or settle_s < 0:
        raise ValueError("--blocks >= 1 and --block-s > --settle-s >= 0")
    order = []
    for k in range(blocks):
        order += ["on", "off"] if k % 2 == 0 else ["off", "on"]
    duration = len(order) * block_s + 2.0
    from hil.run.scenario import load_scenario

    run = HilRun(load_scenario(scenario, build=build),
                 RunOptions(clock="realtime", nodes=nodes, duration=duration, progress=False, cyclictest=False,
                            child_priority=child_priority, build_changes={"realtime": {"phase_lock": True}}))
    out: dict = {}
    err: list = []

    def main():
        try:
            out["metrics"] = run.run()
        except Exception as e:  # reported below
            err.append(e)

    th = threading.Thread(target=main, name="hil-run", daemon=True)
    th.start()
    end = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < end and not err and (run.drive is None or run.drive.t_start is None):
        time.sleep(0.05)
    if err or run.drive is None or run.drive.t_start is None:
        th.join(timeout=5.0)
        raise RuntimeError(f"the run did not start: {err[0] if err else 'timeout'}")
    d = run.rig.daemon
    pl = d.loop.phase_lock
    period = d.loop.period
    rng = random.Random(seed)
    n_off = order.count("off")
    phases = [(i + rng.random()) * period / n_off for i in range(n_off)]
    rng.shuffle(phases)
    pose: dict = {"on": [], "off": []}
    late: dict = {"on": [], "off": []}
    per_block = []
    for cond in order:
        if cond == "on":
            pl.pin(None)
        else:
            pl.pin(phases.pop())
        time.sleep(settle_s)
        d.pose_to_can.clear()
        d.loop.lateness.clear()
        time.sleep(block_s - settle_s)
        p, la = d.pose_to_can.values(), d.loop.lateness.values()
        pose[cond].append(p)
        late[cond].append(la)
        per_block.append({"condition": cond, "phase_us": round(d.loop.phase * 1e6 % (period * 1e6), 1),
                          "pose_to_can_p50_us": _pct(p * 1e6, 50), "lateness_p99_us": _pct(la * 1e6, 99)})
    th.join(timeout=duration + 60.0)
    if err:
        raise err[0]
    m = out.get("metrics", {})
    on, off = _summary(pose["on"], late["on"]), _summary(pose["off"], late["off"])
    halves = on["pose_to_can_us"]["p50"] <= 0.5 * off["pose_to_can_us"]["p50"]
    no_worse = on["lateness_us"]["p99"] <= off["lateness_us"]["p99"]
    return {"nodes": nodes, "rate_hz": run.build.rate_hz, "blocks": blocks, "block_s": block_s, "settle_s": settle_s,
            "on": on, "off": off, "p50_ratio_on_off": (on["pose_to_can_us"]["p50"] / off["pose_to_can_us"]["p50"]
                                                        if off["pose_to_can_us"]["p50"] else None),
            "halves_p50": halves, "lateness_p99_not_raised": no_worse, "keep_on_by_default": bool(halves and no_worse),
            "per_block": per_block, "final_state": m.get("final_state"), "overruns": m.get("overruns"),
            "phase_lock": m.get("phase_lock")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.studies.phase_ab", description=__doc__.split("\n\n")[0])
    p.add_argument("--nodes", choices=("thread", "process"), default="process")
    p.add_argument("--blocks", type=int, default=8, help="on/off block pairs")
    p.add_argument("--block-s", type=float, default=5.0)
    p.add_argument("--settle-s", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--build", default=None, help="the robot build (name or file; default: the scenario's)")
    p.add_argument("--child-priority", type=int, default=0, help="--nodes process: SCHED_FIFO of the children")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    try:
        r = run_ab(a.nodes, a.blocks, a.block_s, a.settle_s, a.seed, build=a.build, child_priority=a.child_priority)
    except (ValueError, RuntimeError, ConfigError, HilError) as e:
        print(f"phase_ab: {e}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(r))
    else:
        for c in ("off", "on"):
            x = r[c]
            print(f"{c:>3}: pose->CAN p50/p99 {x['pose_to_can_us']['p50']:.0f}/{x['pose_to_can_us']['p99']:.0f} us, "
                  f"lateness p50/p99/max {x['lateness_us']['p50']:.0f}/{x['lateness_us']['p99']:.0f}/"
                  f"{x['lateness_us']['max']:.0f} us")
        print(f"on/off p50 ratio {r['p50_ratio_on_off']:.2f}; keep on by default: {r['keep_on_by_default']}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
