"""`tx_us_per_tick`: the CPU cost of one tick's write of the CAN link (CanSender.write: the set-points packed and
the tick's frames sent), frame by frame (one send per frame: what the link did before) vs batched (the tick's
frames in one call: amrd.io.can.fasttx.many_transmitter), alternated in the same run (time.thread_time_ns;
medians of many ticks). paper-n8 at 100 Hz on classic CAN: 8 Commands and the Sync, 9 frames.

Buses: python-can's own SocketcanBus over an AF_UNIX datagram socket standing in for its raw CAN socket (the
robot's send path: one send per frame vs one sendmmsg), and the HIL's cross-process SocketBus (one datagram per
frame vs one for the tick). No vcan is needed; the peer ends are drained between ticks (untimed).
"""
from __future__ import annotations

import socket
import statistics
import time

import numpy as np

from amrd.bench.rx import standin_socketcan_bus


def _drain(peer) -> int:
    n = 0
    for _ in range(64):
        try:
            peer.recv(4096, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return n
        n += 1
    return n


def _ways(kind: str, bus, sock):
    """{"per_frame": (tx, None), "batched": (tx, many)} for the bus's sender."""
    from amrd.io.can import fasttx

    if kind == "socketcan":
        tx, many = fasttx.socketcan_sender(sock), fasttx.socketcan_many_sender(sock)
    else:
        tx, many = bus.send_raw, fasttx.many_transmitter(bus)
    return {"per_frame": (tx, None), "batched": (tx, many)}


def bench_tx(quick: bool) -> dict:
    from amrd.build.config import load_build
    from amrd.io.can.link import CanLink
    from amrd.runtime.ports import ActuatorCommand
    from amrd.testing.socketbus import SocketBus, socket_pair

    reps, block = (40, 25) if quick else (200, 25)
    b = load_build("paper-n8").with_changes(can={"fd": False})
    rng = np.random.default_rng(0)
    cmds = [ActuatorCommand(rng.uniform(-1, 1, b.n), rng.uniform(-10, 10, b.n_w), np.zeros(b.n, bool), True)
            for _ in range(16)]
    out = {}
    for kind in ("socketcan", "socketbus"):
        if kind == "socketcan":
            mine, peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
            bus = standin_socketcan_bus(mine)
        else:
            mine, peer = socket_pair()
            bus = SocketBus(mine)
        try:
            link = CanLink(b, bus=bus)
            link.open(time.time())
            sender = link.tx
            ways = _ways(kind, bus, mine)
            cpu = {k: [] for k in ways}
            tt = time.thread_time_ns
            tick = 0
            for r in range(reps):
                for k in (("per_frame", "batched") if r % 2 else ("batched", "per_frame")):
                    sender.use_transmitters(bus, *ways[k])
                    for _ in range(block):
                        tick += 1
                        c0 = tt()
                        sender.write(cmds[tick % 16], tick, tick * 0.01)
                        cpu[k].append((tt() - c0) / 1e3)
                        _drain(peer)
            c = link.counters
            if c["tx_errors"] or c["tx_frames"] != 9 * tick:
                raise RuntimeError(f"tx bench {kind}: {c['tx_frames']} of {9 * tick} frames sent, {c['tx_errors']} failed")
            before, after = statistics.median(cpu["per_frame"]), statistics.median(cpu["batched"])
            out[kind] = {"frames": 9, "ticks": tick, "per_frame": round(before, 2), "batched": round(after, 2),
                         "ratio": round(after / before, 3)}
        finally:
            bus.shutdown()
            peer.close()
    return out
