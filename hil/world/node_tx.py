"""How the virtual nodes' frames go on their bus: `NodeSender`, chosen once per frame id.

A frame goes through the bus's own sender of its id where the bus has one (amrd.io.can.multi.MultiBus.sender_of:
a node's frame on its node's one bus, through that bus's transmitter alone), else through the bus's transmitter
(amrd.io.can.fasttx). Several frames of one call (a bus's Feedback after its SYNC) go as runs: consecutive frames on
one bus that sends several at once (MultiBus.many_sender_of, the cross-process bus: one datagram per run) in one
call, in their order; from the first frame with no such way on, one by one. The frames, their order on each bus and
the counts (sent, failed) are those of sending each frame by itself.
"""
from __future__ import annotations

import can

from amrd.io.can.fasttx import transmitter


class NodeSender:
    """`send(frames, counters)`: frames [(id, data), ...] on `bus` (CAN FD with bit-rate switching if `fd`); the
    counters' `tx` counts the frames sent, `send_errors` those whose send failed."""

    def __init__(self, bus, fd: bool):
        self.bus = bus
        self.fd = bool(fd)
        self._tx = None  # the bus's transmitter (amrd.io.can.fasttx, chosen at the first send)
        self._tx_of: dict = {}  # per frame id, how it goes on the bus
        self._many_of: dict = {}  # per frame id, how several go at once, or None
        of = getattr(bus, "many_sender_of", None)
        self._many_sender_of = of if callable(of) else None

    def send(self, frames, counters) -> None:
        if len(frames) > 1 and self._many_sender_of is not None:
            frames = self._send_runs(frames, counters)
        tx_of = self._tx_of
        fd = self.fd
        for arb, data in frames:
            tx = tx_of.get(arb)
            if tx is None:
                tx = self._sender(arb)
            try:
                tx(arb, data, fd, fd)
                counters.tx += 1
            except can.CanError:
                counters.send_errors += 1

    def _send_runs(self, frames, counters):
        """Send the runs of consecutive frames that go on one bus together at once, in their order -> the frames
        left to send one by one (none, or every frame from the first that has no such way on)."""
        many_of = self._many_of
        of = self._many_sender_of
        run, start = None, 0
        for k, (arb, _) in enumerate(frames):
            m = many_of.get(arb, False)
            if m is False:
                m = many_of[arb] = of(arb)
            if m is None:  # this frame and the rest one by one
                if run is not None:
                    self._send_many(run, frames[start:k], counters)
                return frames[k:]
            if m is not run:
                if run is not None:
                    self._send_many(run, frames[start:k], counters)
                run, start = m, k
        if run is not None:
            self._send_many(run, frames[start:], counters)
        return ()

    def _send_many(self, send_many, frames, counters) -> None:
        try:
            send_many(frames, self.fd, self.fd)
            counters.tx += len(frames)
        except can.CanError:
            counters.send_errors += len(frames)

    def _sender(self, arb: int):
        """How a frame with id `arb` goes on the bus: the bus's sender of that id where it has one, else its
        transmitter."""
        of = getattr(self.bus, "sender_of", None)
        if callable(of):
            tx = of(arb)
        else:
            tx = self._tx
            if tx is None:
                tx = self._tx = transmitter(self.bus)
        self._tx_of[arb] = tx
        return tx
