"""CPU cost per received frame of the CAN link's drain: python-can's recv(timeout=0.0) (before) vs the fast
reader of amrd.io.can.fastrx (after), alternated in the same run (the machine may be loaded).

A tick's traffic of paper-n8 is sent by the peer end (untimed), then the link's CanReceiver.drain takes it
(timed with time.process_time). Buses: the hil's cross-process SocketBus pair (the reader is its
recv_nowait), the same pair behind the hil's AgeTap and as a two-bus MultiBus, and python-can's virtual
bus (no fast reader: recv as before; the figure shows the drain's own cost). `take` is the reader alone,
no decode.

    python scripts/rx_bench.py [--reps 300] [--json]
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time

import can

import firmware_protocol as fp
from amrd.build.config import load_build
from amrd.io.can.fastrx import reader
from amrd.io.can.link import CanLink
from hil.procs.xbus import AgeTap, SocketBus, feedback_ids, multi, socket_pair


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
    bus = AgeTap(mine, feedback_ids(b)) if kind == "agetap" else mine
    return bus, peer.send, b, lambda: (mine.shutdown(), peer.shutdown())


def measure(kind: str, fd: bool, reps: int) -> dict:
    bus, send, b, close = rig(kind, fd)
    try:
        link = CanLink(b, bus=bus)
        link.open(time.time())
        frames = tick_frames(b, fd)
        n = len(frames)
        ways = {"before": functools.partial(bus.recv, timeout=0.0), "after": reader(bus)}
        drain = {k: [] for k in ways}
        take = {k: [] for k in ways}
        pt = time.process_time
        for r in range(reps):
            for k, t in (ways.items() if r % 2 else reversed(list(ways.items()))):
                for m in frames:
                    send(m)
                now = time.time()
                t0 = pt()
                link.rx.drain(bus, now, t)
                t1 = pt()
                drain[k].append((t1 - t0) / n * 1e6)
                for m in frames:
                    send(m)
                got = 0
                t0 = pt()
                while t() is not None:
                    got += 1
                t1 = pt()
                if got != n:
                    raise SystemExit(f"{kind}: {got} of {n} frames taken")
                take[k].append((t1 - t0) / n * 1e6)
        if link.counters["decode_errors"] or link.counters["foreign_frames"]:
            raise SystemExit(f"{kind}: frames not decoded: {link.counters}")
        out = {"frames": n}
        for what, d in (("drain", drain), ("take", take)):
            b4, af = statistics.median(d["before"]), statistics.median(d["after"])
            out[what] = {"before_us": round(b4, 3), "after_us": round(af, 3), "ratio": round(af / b4, 3)}
        return out
    finally:
        close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if not 1 <= a.reps <= 100_000:
        print("rx_bench: --reps must be 1..100000", file=sys.stderr)
        return 2
    res = {f"{kind}_{'fd' if fd else 'classic'}": measure(kind, fd, a.reps)
           for kind in ("socketbus", "agetap", "multibus", "virtual") for fd in (False, True)}
    if a.json:
        print(json.dumps(res))
    else:
        print(f"{'bus':22s} {'frames':>6s}  {'drain us/frame before -> after (ratio)':40s}  take us/frame before -> after")
        for k, v in res.items():
            d, t = v["drain"], v["take"]
            print(f"{k:22s} {v['frames']:6d}  {d['before_us']:7.2f} -> {d['after_us']:6.2f} ({d['ratio']:.2f})"
                  f"{'':18s}  {t['before_us']:6.2f} -> {t['after_us']:6.2f} ({t['ratio']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
