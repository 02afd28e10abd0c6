"""The virtual nodes and the plant in a process of their own (`amr-hil run --clock realtime --nodes process`).

As on a rig, where the firmware runs on other processors: this process has its own clock
(time.monotonic()), its own scheduling (it blocks on the bus and acts on every Sync it receives) and no
share in the daemon's GIL. Its bus is the other end of the daemon's (`amrd.testing.socketbus` on the host, the
same vcan channel in the guest). At every Sync the plant is advanced by the elapsed time (bounded: a stalled process
does not make the plant jump), the nodes apply their commands and answer with their feedback; then the
ground truth goes into the shared block the mocap process samples (`hil.procs.truth_shm`) and, once the motion
has begun, the recorder takes the daemon's telemetry (received over zenoh, loopback) beside the truth (every
`hil.run.recording.REALTIME_EVERY_S` of motion, not at every Sync: a 1 kHz robot's Syncs leave no time for it). The
result carries the process's CPU share over the motion (`nodes_cpu_pct`) and how old each Sync was when its nodes
acted on it (`sync_age_us`, `hil.world.servo_timing`): a process that falls behind shows in both.

Requests (one JSON line each, answered between Syncs):
  {"op": "begin", "t_start": T}  the motion begins: obstacles move, the recording and the servo timing
                                 restart; reply {"w_start": [...]} (the plant's head pose now)
  {"op": "status"}               {"syncs", "tau", "node_states"}
  {"op": "finish"}               everything the metrics need (series or summary, counters, node stats,
                                 timing, memory); the process then ends
  {"op": "quit"}                 end now
"""
from __future__ import annotations

import base64
import json
import os
import pickle
import socket
import sys
import threading
import time

SYNC_WAIT_S = 0.05
PUMP_BUDGET_S = 0.02  # a drain longer than this (the process fell behind) returns to the requests


def _open_bus(setup: dict, build):
    """The nodes' end: the socket pair's (one per bus) or the socketcan channel(s); several buses
    (can.buses) as one MultiBus routed like the daemon's."""
    import can

    from hil.run.options import parse_bus
    from amrd.testing.socketbus import SocketBus
    from hil.procs.xbus import multi

    buses = build.can.buses
    if setup["bus"] == "socket":
        ends = [SocketBus(socket.socket(fileno=int(fd))) for fd in setup["bus_fds"]]
    elif buses:
        kw = {"fd": True} if build.can.fd else {}
        ends = [can.Bus(interface="socketcan", channel=b["channel"], **kw) for b in buses]
    else:
        iface, chan = parse_bus(setup["bus"])
        return can.Bus(interface=iface, channel=chan)
    return multi(ends, build) if buses else ends[0]


def _world(setup: dict, build):
    """The scenario's plant with its obstacles frozen until the motion begins: (plant, the obstacles'
    velocities to give them at "begin")."""
    from hil.run.scenario import parse_scenario
    from hil.world.plant import Plant

    sc = parse_scenario(setup["scenario"], setup["source"], build=build)
    for s in sc.obstacles:
        s.repeat_s = (sc.soak_repeat_s or sc.duration_s) if setup["soak"] else None
    plant = Plant(build, sc.plant, w0=sc.w0, phi0=sc.phi0, obstacles=sc.obstacles)
    obst_vel = [tuple(ob.vel) for ob in sc.obstacles]
    for ob in plant.obstacles:
        ob.velocity = (0.0, 0.0)  # frozen until the motion begins
    return plant, obst_vel


def _nodes(setup: dict, build, plant, bus):
    """The virtual nodes on `bus`, Sync-driven, stepping the plant (bounded) at each Sync."""
    from hil.world.servo_timing import TimedNodes

    nodes = TimedNodes(build, plant, bus, seed=int(setup["seed"]), sync_timeout=0.5)
    nodes.max_record = 0 if setup["soak"] else int(setup["max_record"])
    nodes.record_applied = not setup["soak"]
    nodes.step_plant_on_sync(max_dt=5.0 / build.rate_hz)
    return nodes


class _Child:
    """The process's motion: the plant, its nodes and the recorder, and what a request changes (the motion's
    start, its CPU share). `on_sync()` after each Sync the nodes took; `handle(req)` -> True when the process
    is to end."""

    def __init__(self, setup: dict, build, plant, obst_vel, nodes, truth, recorder, state, memtrace, reply, rss_kb):
        self.plant, self.obst_vel, self.nodes, self.truth = plant, obst_vel, nodes, truth
        self.recorder, self.state, self.memtrace, self.reply, self.rss_kb = recorder, state, memtrace, reply, rss_kb
        self.warmup_s = float(setup.get("warmup_s", 120.0))
        self.rss0 = rss_kb()
        self.t_start = None
        self.tau = 0.0
        self.cpu0 = None  # (process CPU time, monotonic) at "begin": the process's share of a core over the motion

    def on_sync(self) -> None:
        """The truth for the mocap, the recording once the motion has begun, then the nodes' answers."""
        now = time.monotonic()
        plant = self.plant
        self.truth.write(plant.w(), plant.obstacle_positions())
        if self.t_start is not None:
            self.tau = now - self.t_start
            self.recorder.record(self.tau, self.state.take())
            if self.memtrace is not None and self.tau >= self.warmup_s:
                self.memtrace.mark()
        self.nodes.pump(now, now_fn=time.monotonic, budget_s=PUMP_BUDGET_S)

    def handle(self, req: dict) -> bool:
        op = req.get("op")
        nodes, plant = self.nodes, self.plant
        if op == "begin":
            self.t_start = float(req["t_start"])
            for ob, v in zip(plant.obstacles, self.obst_vel):
                ob.velocity = v
            self.recorder.clear()
            nodes.clear_timing()
            self.cpu0 = (time.process_time(), time.monotonic())
            self.reply({"ok": True, "w_start": [float(x) for x in plant.w()]})
        elif op == "status":
            self.reply({"ok": True, "syncs": nodes.counters.syncs, "tau": self.tau,
                        "node_states": [s.name for s in nodes.states()]})
        elif op == "finish":
            res = _result(self.recorder, nodes, plant, self.truth, self.rss0, self.rss_kb(),
                          self.memtrace.report() if self.memtrace is not None else None, cpu_share(self.cpu0))
            self.reply({"ok": True, "result": res})
            return True
        elif op == "quit":
            return True
        else:
            self.reply({"ok": False, "error": f"unknown op {op!r}"})
        return False


def main() -> int:
    from amrd import payloads
    from amrd.build.config import parse_build
    from amrd.io.zenoh.config import loopback

    from hil.procs.child import Requests, apply_priority, reply, rss_kb
    from hil.run.recording import REALTIME_EVERY_S, Recorder, StateTap
    from hil.procs.truth_shm import Truth

    setup = json.loads(sys.stdin.readline())
    memtrace = None
    if setup.get("trace_memory"):  # --trace-memory: this process's Python heap after the warm-up too
        from hil.results.memtrace import MemoryTrace

        memtrace = MemoryTrace()
    build = parse_build(setup["build"], "nodes process setup")
    plant, obst_vel = _world(setup, build)
    bus = _open_bus(setup, build)
    nodes = _nodes(setup, build, plant, bus)
    truth = Truth(int(setup["truth_fd"]), int(setup["max_obstacles"]))
    truth.write(plant.w(), plant.obstacle_positions())
    recorder = Recorder(build, plant, keep_series=bool(setup["keep_series"]), max_record=int(setup["max_record"]),
                        every_s=REALTIME_EVERY_S)

    import zenoh

    state = StateTap(payloads.loads)
    session = zenoh.open(loopback(int(setup["zenoh_port"]), listen=False))
    sub = session.declare_subscriber(payloads.keys(build.zenoh.robot)["state"], state.on_state)
    requests = Requests()
    sched = apply_priority(int(setup.get("priority", 0)))
    reply({"ok": True, "ready": True, "pid": os.getpid(), "sched": sched})
    child = _Child(setup, build, plant, obst_vel, nodes, truth, recorder, state, memtrace, reply, rss_kb)
    end = time.monotonic() + float(setup["seconds"])
    try:
        finished = False
        while not finished and time.monotonic() < end and not requests.eof.is_set():
            if nodes.wait_sync(time.monotonic, timeout=SYNC_WAIT_S):
                child.on_sync()
            for req in requests.take():
                finished = child.handle(req) or finished
    finally:
        for part in (sub, session):
            try:
                (part.undeclare if part is sub else part.close)()
            except Exception:
                pass
        bus.shutdown()
    return 0


def cpu_share(since) -> float | None:
    """This process's CPU time (every thread) since `since` = (process_time, monotonic) as a % of one core."""
    if since is None:
        return None
    wall = time.monotonic() - since[1]
    return 100.0 * (time.process_time() - since[0]) / wall if wall > 0 else None


def _result(recorder, nodes, plant, truth, rss0: int, rss1: int, memtrace: dict | None = None,
            cpu_pct: float | None = None) -> str:
    """The metrics' inputs, pickled (parent and child are the same program: a trusted pipe)."""
    c = nodes.counters
    doc = {
        "series": recorder.arrays(), "summary": recorder.summary,
        "counters": dict(vars(c)),
        "node_stats": [{"gaps": nd.stats.gaps, "timeouts": nd.stats.timeouts} for nd in nodes.nodes],
        "node_states": [s.name for s in nodes.states()],
        "contacts": int(plant.contacts), "slip_summary": plant.slip_summary(),
        "pitch_transition_s": plant.pitch_transition_s, "support_summary": plant.support_summary(),
        "timing": {**nodes.timing(), "nodes_cpu_pct": cpu_pct}, "rss_kb": {"start": rss0, "end": rss1}, "memtrace": memtrace,
    }
    return base64.b64encode(pickle.dumps(doc)).decode()


def decode_result(s: str) -> dict:
    return pickle.loads(base64.b64decode(s))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
