"""The HIL nodes' process's CPU per Sync, this checkout against another, in lock-step, run side by side.

Each run is a fresh process whose imports come from one checkout (PYTHONPATH): the nodes' side of
`hil.procs.node_process` (TimedNodes on the two ends of cross-process socket pairs routed as the build's buses,
the plant stepped at each Sync, the truth block written, the real-time recorder's samples every
REALTIME_EVERY_S) driven by a host side in the same thread that sends each tick's SyncCommand (and CommandHigh)
and reads the Feedback back. Only the nodes' side is timed: the thread's CPU time (time.thread_time) from the
tick's frames sent to the nodes' last frame sent, per tick. The set-points: every node enabled, yaw rates turning
slowly, the wheels driven, and one axis after the other lifted for LIFT_S in every LIFT_EVERY_S (pitch transitions, at
which the support is solved every substep).

    python scripts/nodes_cpu_ab.py OTHER_CHECKOUT [--rows n8_100hz,n8_1khz,n16_500hz] [--seconds 3] [--reps 3]

Rows: n8_100hz is paper-n8 at 100 Hz on classic CAN, one bus (Command per node, then Sync); the others CAN FD,
two buses (nodes 1..n/2, n/2+1..n).

A repetition runs one process of each checkout at the same time (a loaded host slows both alike; which one starts
first alternates). Prints per row and checkout: CPU per tick [us] mean / p50 / p99, the mean over ticks in a pitch
transition and out of one, the nodes' final states (all OPERATIONAL, no tip, or the run says so), the head's final
pose and a digest of every frame the nodes sent (equal digests: the same run, frame for frame); then the median over
the pairs of this checkout's CPU per tick over the other's.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys

#: row -> (axes, rate [Hz], CAN FD on two buses; else classic CAN on the build's one bus)
ROWS = {"n8_1khz": (8, 1000.0, True), "n16_500hz": (16, 500.0, True), "n8_500hz": (8, 500.0, True),
        "n8_100hz": (8, 100.0, False)}
LIFT_EVERY_S = 1.0  # a lift of one axis every this many seconds of plant time
LIFT_S = 0.4  # held lifted this long (a transition of pitch_transition_s at either end)


def _build(n: int, hz: float, fd: bool):
    import copy

    from amrd.bench.common import scaled_build
    from amrd.build.config import load_build, parse_build

    b = load_build("paper-n8") if n == 8 else scaled_build(n)
    d = copy.deepcopy(b.raw)
    d["control"]["rate_hz"] = float(hz)
    d["can"]["fd"] = fd
    h = n // 2
    if fd:
        d["can"]["buses"] = [{"channel": "can0", "nodes": list(range(1, h + 1))},
                             {"channel": "can1", "nodes": list(range(h + 1, n + 1))}]
    if n > 10:
        d.setdefault("selection", {})["strategy"] = "beam"
    return parse_build(d)


def tick_frames(proto, fd: bool, k: int, sp: dict) -> list[tuple[int, bytes]]:
    """One tick's frames, in sending order: FD the (CommandHigh and) SyncCommand; classic a Command per node, then
    the Sync."""
    import firmware_protocol as fp

    if fd:
        return proto.encode_tick(k, sp)
    cmds = [proto.encode(fp.Command(nid, s.yaw_rate, s.wheel_rate, s.lift, s.enable, k & 0xFF))
            for nid, s in sp.items()]
    return cmds + [proto.encode(fp.Sync(k & 0xFFFF))]


def worker(n: int, hz: float, fd: bool, seconds: float) -> dict:
    """One run in this process's checkout -> its figures."""
    import hashlib
    import socket
    import time

    import firmware_protocol as fp

    from amrd.testing.socketbus import SocketBus, socket_pair
    from hil.procs.truth_shm import Truth, create
    from hil.procs.xbus import multi
    from hil.run.recording import REALTIME_EVERY_S, Recorder
    from hil.run.scenario import load_scenario
    from hil.world.plant import Plant
    from hil.world.servo_timing import TimedNodes

    build = _build(n, hz, fd)
    sc = load_scenario("paper")
    plant = Plant(build, sc.plant, w0=sc.w0, phi0=sc.phi0, obstacles=sc.obstacles)
    pairs = [socket_pair() for _ in build.can.buses or [None]]
    hosts = [SocketBus(a) for a, _ in pairs]
    ends = [SocketBus(socket.socket(fileno=b.detach())) for _, b in pairs]
    host, bus = (multi(hosts, build), multi(ends, build)) if build.can.buses else (hosts[0], ends[0])
    nodes = TimedNodes(build, plant, bus, seed=0, sync_timeout=0.5)
    nodes.max_record = 0
    nodes.record_applied = True
    nodes.step_plant_on_sync(max_dt=5.0 / hz)
    truth = Truth(create(8), 8)
    recorder = Recorder(build, plant, keep_series=True, max_record=200_000, every_s=REALTIME_EVERY_S)
    proto = fp.protocol(2 if fd else 1)
    fb = proto.FEEDBACK_BASE
    mask = proto.NODE_ID_MASK
    wheeled = {nid: len(build.wheels_on_axis[i]) for i, nid in enumerate(build.node_ids)}
    ticks = int(round(seconds * hz))
    cpu, lifting = [], []
    fed = 0
    wire = hashlib.blake2b(digest_size=8)  # every frame the nodes sent, in order: the same run gives the same digest
    try:
        for k in range(ticks):
            t = k / hz
            on = k >= 2
            phase = t % LIFT_EVERY_S
            lifted = int(t // LIFT_EVERY_S) % n if 0.1 <= phase < 0.1 + LIFT_S else -1
            sp = {}
            for i, nid in enumerate(build.node_ids):
                w = 2.0 if on else 0.0
                sp[nid] = fp.Setpoint(yaw_rate=0.1 * math.sin(2.0 * math.pi * 0.5 * t + i) if on else 0.0,
                                      wheel_rate=(w if wheeled[nid] > 0 else 0.0, w if wheeled[nid] > 1 else 0.0),
                                      lift=on and i == lifted, enable=on)
            for arb, data in tick_frames(proto, fd, k, sp):
                host.send_raw(arb, data, fd, fd)
            c0 = time.thread_time()  # the nodes' side as node_process.main runs it
            assert nodes.wait_sync(lambda: t, timeout=1.0)  # plant time: the same substeps in every run
            truth.write(plant.w(), plant.obstacle_positions())
            recorder.record(t, None)
            nodes.pump(t)
            c1 = time.thread_time()
            while (m := host.recv_nowait()) is not None:
                wire.update(m.arbitration_id.to_bytes(2, "little") + bytes(m.data))
                if m.arbitration_id & ~mask == fb:
                    fed += 1
            cpu.append(c1 - c0)
            lifting.append(bool(plant.pitch.settled(plant.lift_req).all()) is False)
    finally:
        host.shutdown()
        bus.shutdown()
    warm = int(0.2 * hz)  # the first 0.2 s: imports' first calls, caches
    cpu, lifting = cpu[warm:], lifting[warm:]
    us = sorted(1e6 * c for c in cpu)
    tr = [1e6 * c for c, m in zip(cpu, lifting) if m]
    st = [1e6 * c for c, m in zip(cpu, lifting) if not m]
    return {"ticks": len(us), "mean_us": statistics.fmean(us), "p50_us": us[len(us) // 2],
            "p99_us": us[int(0.99 * (len(us) - 1))],
            "transition_mean_us": statistics.fmean(tr) if tr else None, "transition_share": len(tr) / len(us),
            "steady_mean_us": statistics.fmean(st) if st else None,
            "fed_per_tick": fed / ticks, "states": sorted({s.name for s in nodes.states()}),
            "tipped": bool(plant.tipped), "w_end": [float(x) for x in plant.w()], "wire": wire.hexdigest(),
            "tree": os.path.dirname(os.path.dirname(os.path.abspath(fp.__file__)))}


def start_in(tree: str, row: str, seconds: float) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.path.abspath(tree), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker", row, "--seconds", str(seconds)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def result_of(p: subprocess.Popen, tree: str, seconds: float) -> dict:
    try:
        out, err = p.communicate(timeout=120 + 20 * seconds)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        raise SystemExit(f"the run in {tree} gave no result within {120 + 20 * seconds:g} s") from None
    if p.returncode != 0:
        raise SystemExit(f"the run in {tree} failed: {(err.strip().splitlines() or ['?'])[-1]}")
    return json.loads(out.strip().splitlines()[-1])


def run_pair(trees, row: str, seconds: float) -> list[dict]:
    """One run in each checkout at the same time (the host's load falls on both alike)."""
    procs = [start_in(tree, row, seconds) for _, tree in trees]
    return [result_of(p, tree, seconds) for p, (_, tree) in zip(procs, trees)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", nargs="?", help="the other checkout (its root); omitted: this one only")
    ap.add_argument("--rows", default="n8_100hz,n8_1khz,n16_500hz", help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--seconds", type=float, default=3.0, help="plant seconds per run")
    ap.add_argument("--reps", type=int, default=3, help="runs per row and checkout, side by side")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        print(json.dumps(worker(*ROWS[a.worker], a.seconds)))
        return 0
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    trees = [("this", here)] + ([("other", a.other)] if a.other else [])
    for row in a.rows.split(","):
        if row not in ROWS:
            raise SystemExit(f"--rows: unknown row {row!r}; choose from {', '.join(ROWS)}")
        res = {name: [] for name, _ in trees}
        for rep in range(max(1, min(a.reps, 20))):
            pair = trees if rep % 2 == 0 else trees[::-1]  # which one starts first alternates
            for (name, _), r in zip(pair, run_pair(pair, row, a.seconds)):
                res[name].append(r)
        for name, tree in trees:
            rs = res[name]
            f = lambda k: statistics.median(r[k] for r in rs if r[k] is not None)  # noqa: E731
            print(f"{row:10s} {name:5s} CPU/tick mean {f('mean_us'):7.0f} p50 {f('p50_us'):7.0f}"
                  f" p99 {f('p99_us'):7.0f} us"
                  f"  transition {f('transition_mean_us'):7.0f} ({100 * f('transition_share'):.0f} % of ticks)"
                  f"  steady {f('steady_mean_us'):7.0f}  fed/tick {f('fed_per_tick'):.1f}"
                  f"  states {rs[-1]['states']} tipped {rs[-1]['tipped']}  w_end {rs[-1]['w_end']}"
                  f" wire {rs[-1]['wire']}"
                  f"  [{rs[-1]['tree']}]")
        if len(trees) == 2:
            ratio = statistics.median(x["mean_us"] / y["mean_us"] for x, y in zip(res["this"], res["other"]))
            print(f"{row:10s} this / other CPU per tick, median over {len(res['this'])} simultaneous pairs: "
                  f"{ratio:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
