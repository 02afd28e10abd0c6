"""CPU cost per received frame of the CAN link's read (the daemon tick's `read` phase): a tick's node
traffic of paper-n8 sent by the peer end (untimed), then taken by `CanLink.read` (timed with
time.process_time, many repetitions; the machine may be loaded, so medians).

Buses: the cross-process stand-in SocketBus pair (amrd.testing.socketbus: what `amr-hil run --nodes process`
and `amrd bench` use), two pairs as a MultiBus (can.buses), and python-can's virtual bus (no fast reader there: python-can's recv, so the figure is the drain's own cost).
Classic: Feedback + WheelFeedback + Heartbeat per node (24 frames); FD: FeedbackFD + Heartbeat (16).

`read_us`: CanLink.read per frame as this tree does it. `take_us`: taking the frames alone, python-can's
recv(timeout=0.0) (`recv`) vs the fast reader (`fast`, amrd.io.can.fastrx), alternated in the same run.

    python scripts/rx_bench.py [--reps 300] [--json]
    python scripts/rx_bench.py --compare OTHER_TREE [--rounds 5]   # read_us of another checkout (its amrd,
        hil and firmware_protocol on PYTHONPATH) and of this one, alternated in turns of subprocesses
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import can

import firmware_protocol as fp
from amrd.build.config import load_build
from amrd.io.can.link import CanLink
from amrd.testing.socketbus import SocketBus, socket_pair
from hil.procs.xbus import multi

try:
    from amrd.io.can.fastrx import reader
except ImportError:  # a tree without the fast path (--compare)
    reader = None

KINDS = ("socketbus", "multibus", "virtual")


def tick_frames(b, fd: bool) -> list:
    """One tick of node traffic: classic Feedback + WheelFeedback per node + a Heartbeat each; FD FeedbackFD."""
    p = fp.protocol(2 if fd else 1)
    out = []
    for nid in b.node_ids:
        if fd:
            out.append(fp.FeedbackFD(nid, 0.1, 0.2, fp.PitchState.GROUNDED, fp.Fault.NONE, 3, (1.0, 2.0), (0.5, -0.5)))
        else:
            out.append(fp.Feedback(nid, 0.1, 0.2, fp.PitchState.GROUNDED, fp.Fault.NONE, 3))
            out.append(fp.WheelFeedback(nid, (1.0, 2.0), (0.5, -0.5)))
        out.append(fp.Heartbeat(nid, fp.NodeState.OPERATIONAL, 0, p.PROTOCOL_VERSION))
    msgs = [p.to_can_message(m) for m in out]
    if fd:
        for m in msgs:
            m.is_fd, m.bitrate_switch = True, True
    return msgs


def rig(kind: str, fd: bool):
    """(the link's bus, the peer's send, the build, a closer)."""
    b = load_build("paper-n8").with_changes(can={"fd": fd})
    if kind == "virtual":
        ch = f"rxbench-{os.getpid()}-{fd}"
        kw = {"protocol": can.CanProtocol.CAN_FD} if fd else {}
        mine, peer = can.Bus(interface="virtual", channel=ch, **kw), can.Bus(interface="virtual", channel=ch, **kw)
        return mine, peer.send, b, lambda: (mine.shutdown(), peer.shutdown())
    if kind == "multibus":
        b = b.with_changes(can={"buses": [{"channel": "can0", "nodes": list(b.node_ids[:4])},
                                          {"channel": "can1", "nodes": list(b.node_ids[4:])}]})
        pairs = [socket_pair() for _ in range(2)]
        mine = multi([SocketBus(x) for x, _ in pairs], b)
        peer = multi([SocketBus(y) for _, y in pairs], b)
        return mine, peer.send, b, lambda: (mine.shutdown(), peer.shutdown())
    x, y = socket_pair()
    mine, peer = SocketBus(x), SocketBus(y)
    return mine, peer.send, b, lambda: (mine.shutdown(), peer.shutdown())


def measure(kind: str, fd: bool, reps: int, take: bool = True) -> dict:
    bus, send, b, close = rig(kind, fd)
    try:
        link = CanLink(b, bus=bus)
        t = time.time()
        link.open(t)
        frames = tick_frames(b, fd)
        n = len(frames)
        pt = time.process_time
        ways = {"recv": lambda: bus.recv(timeout=0.0)}
        if take and reader is not None:
            ways["fast"] = reader(bus)
        reads, takes = [], {k: [] for k in ways}
        for r in range(reps):
            for m in frames:
                send(m)
            t += 0.01
            t0 = pt()
            link.read(t)
            reads.append((pt() - t0) / n * 1e6)
            for k, tk in (ways.items() if r % 2 else reversed(list(ways.items()))):
                for m in frames:
                    send(m)
                got = 0
                t0 = pt()
                while tk() is not None:
                    got += 1
                takes[k].append((pt() - t0) / n * 1e6)
                if got != n:
                    raise SystemExit(f"{kind}: {got} of {n} frames taken")
        c = link.counters
        if c["rx_frames"] != reps * n or c["decode_errors"] or c["foreign_frames"]:
            raise SystemExit(f"{kind}: not every frame decoded: {c}")
        out = {"frames": n, "read_us": round(statistics.median(reads), 3)}
        out.update({f"take_{k}_us": round(statistics.median(v), 3) for k, v in takes.items()})
        return out
    finally:
        close()


def run(reps: int, take: bool = True) -> dict:
    return {f"{kind}_{'fd' if fd else 'classic'}": measure(kind, fd, reps, take) for kind in KINDS for fd in (False, True)}


def compare(other: str, rounds: int, reps: int) -> dict:
    """read_us of `other` (a checkout's directory) and of this tree, in alternating subprocesses."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    got = {"other": [], "this": []}
    for r in range(rounds):
        for which in (("other", "this") if r % 2 == 0 else ("this", "other")):
            env = dict(os.environ, PYTHONPATH=other if which == "other" else here)
            p = subprocess.run([sys.executable, os.path.abspath(__file__), "--json", "--reps", str(reps), "--no-take"],
                               env=env, capture_output=True, text=True, timeout=600, cwd="/")
            if p.returncode:
                raise SystemExit(f"rx_bench ({which}) failed: {p.stderr.strip()[-400:]}")
            got[which].append(json.loads(p.stdout))
    out = {}
    for k in got["this"][0]:
        a = statistics.median(x[k]["read_us"] for x in got["other"])
        b = statistics.median(x[k]["read_us"] for x in got["this"])
        out[k] = {"frames": got["this"][0][k]["frames"], "other_read_us": round(a, 3), "this_read_us": round(b, 3),
                  "ratio": round(b / a, 3)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--compare", metavar="OTHER_TREE")
    ap.add_argument("--no-take", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if not 1 <= a.reps <= 100_000 or not 1 <= a.rounds <= 100:
        print("rx_bench: --reps must be 1..100000 and --rounds 1..100", file=sys.stderr)
        return 2
    if a.compare:
        if not os.path.isdir(os.path.join(a.compare, "amrd")):
            print(f"rx_bench: --compare {a.compare}: no amrd package there; give a checkout's directory", file=sys.stderr)
            return 2
        res = compare(os.path.abspath(a.compare), a.rounds, a.reps)
        if a.json:
            print(json.dumps(res))
        else:
            print(f"{'bus':18s} {'frames':>6s}  read us/frame: other -> this (ratio)")
            for k, v in res.items():
                print(f"{k:18s} {v['frames']:6d}  {v['other_read_us']:6.2f} -> {v['this_read_us']:6.2f} ({v['ratio']:.2f})")
        return 0
    res = run(a.reps, take=not a.no_take)
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"{'bus':18s} {'frames':>6s}  {'read us/frame':>13s}  take us/frame: recv -> fast (ratio)")
    for k, v in res.items():
        fast = v.get("take_fast_us")
        tail = f"{v['take_recv_us']:6.2f} -> {fast:6.2f} ({fast / v['take_recv_us']:.2f})" if fast else f"{v['take_recv_us']:6.2f}"
        print(f"{k:18s} {v['frames']:6d}  {v['read_us']:13.2f}  {tail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
