"""The mocap emulator in a third process: it samples the plant's ground truth from the shared block the
nodes' process writes (`hil.procs.truth_shm`), at its own rate on its own clock, and publishes over zenoh
(loopback, scouting off) with the host's UNIX time as the stamp, exactly as `hil.world.mocap.Mocap` does in the
other modes (noise, dropout, latency from the scenario's `mocap` section).

Real time: under `--child-priority P` the process runs SCHED_FIFO P, and when the build asks
`realtime.zenoh_fifo_priority` Z the zenoh session is opened with the process at SCHED_FIFO Z, so zenoh's
threads that transmit the poses run at Z (as the daemon's receiving ones do, amrd.io.zenoh.link).

Requests: {"op": "status"} -> {"sampled", "published", "dropped"}; {"op": "finish"} -> the same, and the
process ends; {"op": "quit"}.
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np


class TruthView:
    """What `Mocap` reads of a plant, taken from the shared block (the last good copy if a read is torn)."""

    def __init__(self, truth, w0, obstacle_specs):
        self.truth = truth
        self.obstacle_specs = list(obstacle_specs)
        self._w = np.asarray(w0, dtype=float)
        self._obs = np.zeros((0, 2))

    def refresh(self) -> None:
        got = self.truth.read()
        if got is not None:
            self._w, self._obs = got

    def w(self) -> np.ndarray:
        return self._w.copy()

    def obstacle_radii(self) -> np.ndarray:
        return np.array([o.radius for o in self.obstacle_specs], dtype=float)

    def obstacle_positions(self) -> np.ndarray:
        return self._obs


def zenoh_priority(build, child_priority: int) -> int:
    """The SCHED_FIFO priority of the mocap's zenoh threads: the build's realtime.zenoh_fifo_priority when
    the children run real time (`--child-priority` > 0), else 0 (zenoh's default threads)."""
    return int(build.realtime.zenoh_fifo_priority) if child_priority > 0 else 0


def main() -> int:
    from amrd.build.config import parse_build
    from amrd.io.zenoh.config import loopback
    from amrd.runtime.clock import SystemWallClock
    from amrd.runtime.realtime import describe_threads, threads_started_fifo

    from hil.procs.child import Requests, apply_priority, reply
    from hil.world.mocap import Mocap
    from hil.run.scenario import parse_scenario
    from hil.procs.truth_shm import Truth

    setup = json.loads(sys.stdin.readline())
    build = parse_build(setup["build"], "mocap process setup")
    sc = parse_scenario(setup["scenario"], setup["source"], build=build)
    truth = Truth(int(setup["truth_fd"]), int(setup["max_obstacles"]))
    view = TruthView(truth, sc.w0, sc.obstacles)
    import zenoh

    prio = int(setup.get("priority", 0))
    with threads_started_fifo(zenoh_priority(build, prio)) as zrt:  # zenoh's transmit threads inherit it
        session = zenoh.open(loopback(int(setup["zenoh_port"]), listen=False))
    mocap = Mocap(view, sc.mocap, build.zenoh.robot, session, seed=int(setup["seed"]) + 1,
                  wall=SystemWallClock())
    requests = Requests()
    sched = apply_priority(prio) + "; zenoh threads: " + describe_threads(zrt)
    reply({"ok": True, "ready": True, "pid": os.getpid(), "sched": sched})
    period = 1.0 / sc.mocap.rate_hz
    end = time.monotonic() + float(setup["seconds"])
    nxt = time.monotonic()
    done = False

    def counts():
        return {"sampled": mocap.sampled, "published": mocap.published, "dropped": mocap.dropped,
                "torn_reads": truth.torn_reads}

    try:
        while not done and time.monotonic() < end and not requests.eof.is_set():
            now = time.monotonic()
            view.refresh()
            mocap.update(now)
            for req in requests.take():
                op = req.get("op")
                if op in ("status", "finish"):
                    reply({"ok": True, **counts()})
                    done = done or op == "finish"
                elif op == "quit":
                    done = True
                else:
                    reply({"ok": False, "error": f"unknown op {op!r}"})
            nxt += period
            dt = nxt - time.monotonic()
            if dt > 0:
                time.sleep(dt)
            else:
                nxt = time.monotonic()  # late: sample at once, no catching up
    finally:
        mocap.close()
        try:
            session.close()
        except Exception:
            pass
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
