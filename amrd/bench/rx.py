"""`rx_us_per_frame`: the CPU cost per received frame of the CAN link's SocketCAN receive path, python-can's
`SocketcanBus.recv(timeout=0.0)` (what the drain called before) vs the fast reader
(amrd.io.can.fastrx.socketcan_reader) one recvmsg a frame (`fast`) and one recvmmsg for the frames waiting
(`batched`), the three alternated in the same run (time.process_time; medians). `ratio`: fast / recv;
`batch_ratio`: batched / fast.

No vcan is needed: python-can's own SocketcanBus object reads an AF_UNIX datagram socket that stands in
for its raw CAN socket (the kernel stamps each datagram, SO_TIMESTAMPNS, as it stamps CAN frames), fed
with packed struct can_frame / canfd_frame records of one tick of paper-n8 (classic: Feedback,
WheelFeedback and Heartbeat per node, 24 frames; FD: FeedbackFD and Heartbeat, 16). `take`: taking the
frames alone; `drain`: CanReceiver.drain of them (taking, decoding, node state), each way.
"""
from __future__ import annotations

import socket
import statistics
import struct
import time

_SO_TIMESTAMPNS = 35
_HEADER = struct.Struct("=IBB1xB")


def tick_records(fd: bool) -> list[bytes]:
    import firmware_protocol as fp
    from amrd.build.config import load_build

    p = fp.protocol(2 if fd else 1)
    out = []
    for nid in load_build("paper-n8").node_ids:
        if fd:
            msgs = [fp.FeedbackFD(nid, 0.1, 0.2, fp.PitchState.GROUNDED, fp.Fault.NONE, 3, (1.0, 2.0), (0.5, -0.5))]
        else:
            msgs = [fp.Feedback(nid, 0.1, 0.2, fp.PitchState.GROUNDED, fp.Fault.NONE, 3),
                    fp.WheelFeedback(nid, (1.0, 2.0), (0.5, -0.5))]
        msgs.append(fp.Heartbeat(nid, fp.NodeState.OPERATIONAL, 0, p.PROTOCOL_VERSION))
        for m in msgs:
            arb, data = p.encode(m)
            if fd:
                out.append(_HEADER.pack(arb, len(data), 0x01, 0) + data.ljust(64, b"\x00"))  # BRS
            else:
                out.append(_HEADER.pack(arb, len(data), 0, 0) + data.ljust(8, b"\x00"))
    return out


def standin_socketcan_bus(sock):
    """python-can's SocketcanBus over `sock` (its recv path as on the robot; its raw socket stood in)."""
    import can
    from can.interfaces.socketcan import SocketcanBus

    bus = SocketcanBus.__new__(SocketcanBus)  # what SocketcanBus / BusABC.__init__ set, but the raw socket's options
    bus.socket, bus.channel, bus._bcm_sockets, bus._is_filtered = sock, "can0", {}, False
    bus._can_protocol = can.CanProtocol.CAN_FD
    bus._periodic_tasks, bus._filters, bus._is_shutdown = [], None, False
    return bus


def bench_rx(quick: bool) -> dict:
    from amrd.build.config import load_build
    from amrd.io.can.fastrx import socketcan_reader
    from amrd.io.can.link import CanLink

    reps = 60 if quick else 400
    out = {}
    for fd in (False, True):
        recs = tick_records(fd)
        n = len(recs)
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        bus = standin_socketcan_bus(b)
        try:
            b.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            link = CanLink(load_build("paper-n8").with_changes(can={"fd": fd}), bus=bus)
            link.open(time.time())
            ways = {"recv": lambda: bus.recv(timeout=0.0), "fast": socketcan_reader(b, "can0", batched=False),
                    "batched": socketcan_reader(b, "can0", batched=True)}
            names = list(ways)
            take = {k: [] for k in ways}
            drain = {k: [] for k in ways}
            pt = time.process_time
            for r in range(reps):
                for k in names[r % 3:] + names[:r % 3]:
                    t = ways[k]
                    for rec in recs:
                        a.send(rec)
                    got = 0
                    t0 = pt()
                    while t() is not None:
                        got += 1
                    take[k].append((pt() - t0) / n * 1e6)
                    for rec in recs:
                        a.send(rec)
                    t0 = pt()
                    link.rx.drain(bus, time.time(), t)
                    drain[k].append((pt() - t0) / n * 1e6)
                    if got != n:
                        raise RuntimeError(f"rx bench: {got} of {n} frames taken")
            c = link.counters
            if c["rx_frames"] != len(ways) * reps * n or c["decode_errors"]:
                raise RuntimeError(f"rx bench: not every frame decoded ({c['rx_frames']} of {len(ways) * reps * n})")
            row = {"frames": n}
            for what, d in (("take", take), ("drain", drain)):
                before, after, batched = (statistics.median(d[k]) for k in ("recv", "fast", "batched"))
                row[what] = {"recv": round(before, 3), "fast": round(after, 3), "ratio": round(after / before, 3),
                             "batched": round(batched, 3), "batch_ratio": round(batched / after, 3)}
            out["fd" if fd else "classic"] = row
        finally:
            bus.shutdown()
            a.close()
    return out
