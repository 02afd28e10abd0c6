"""How the virtual nodes' frames go on their bus: `NodeSender`, the daemon's send path (amrd.io.can.fasttx).

Several frames of one call (a bus's Feedback after its SYNC) go through the bus's `send_many`, chosen once
(fasttx.many_transmitter: a MultiBus's, each bus's frames in one call in their order; the cross-process bus's
datagrams; one sendmmsg on SocketCAN), with its contract: every frame tried, the ones that did not go out named.
One frame, or every frame on a bus with no such way, goes through the bus's sender of its id where the bus has
one (amrd.io.can.multi.MultiBus.sender_of: a node's frame on its node's one bus, through that bus's transmitter
alone), else through the bus's transmitter. The frames, their order on each bus and the counts (sent, failed)
are those of sending each frame by itself.
"""
from __future__ import annotations

import can

from amrd.io.can.fasttx import SendManyError, many_transmitter, transmitter


class NodeSender:
    """`send(frames, counters)`: frames [(id, data), ...] on `bus` (CAN FD with bit-rate switching if `fd`); the
    counters' `tx` counts the frames sent, `send_errors` those whose send failed."""

    def __init__(self, bus, fd: bool):
        self.bus = bus
        self.fd = bool(fd)
        self._tx = None  # the bus's transmitter (amrd.io.can.fasttx, chosen at the first send)
        self._tx_of: dict = {}  # per frame id, how it goes on the bus
        self._many = False  # the bus's send_many (fasttx.many_transmitter, chosen at the first send), None: none

    def send(self, frames, counters) -> None:
        if len(frames) > 1:
            many = self._many
            if many is False:
                many = self._many = many_transmitter(self.bus)
            if many is not None:
                self._send_many(many, frames, counters)
                return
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

    def _send_many(self, many, frames, counters) -> None:
        try:
            many(frames, self.fd, self.fd)
            counters.tx += len(frames)
        except SendManyError as e:  # the frames named did not go out, every other one did
            counters.tx += len(frames) - len(e.failures)
            counters.send_errors += len(e.failures)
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
