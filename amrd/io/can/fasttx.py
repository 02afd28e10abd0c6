"""The CAN link's send fast path: "put this standard-id data frame on the bus now", chosen once per bus.

python-can's `bus.send(can.Message)` costs several microseconds per frame before the frame reaches the socket
(a Message, a log call or two, a select() of the socket, struct can_frame built attribute by attribute); the
link sends every frame of every tick through it. `transmitter(bus)` picks, once (when the link first sends on
the bus), a cheaper way to send one frame, a callable `tx(arbitration_id, data, is_fd, bitrate_switch)` that
raises on a failed send as the bus's send(timeout=0.0) raises (the link counts it, never raises it):

- a bus that offers `send_raw(arbitration_id, data, is_fd, bitrate_switch)` (duck typing: the method is the
  contract: a standard-id data frame, never waiting, errors as send(timeout=0.0) raises them): that method.
  The hil's cross-process bus (amrd.testing.socketbus.SocketBus) and amrd.io.can.multi.MultiBus (each of its
  buses through its own transmitter, its routing, echo record and error naming as its send) offer it.
- python-can's SocketcanBus (the robot) bound to one interface: the struct can_frame / canfd_frame python-can's
  build_can_frame would build (`socketcan_frame`), written with one non-blocking `send` on its raw socket; a
  full socket buffer (EAGAIN) is python-can's CanOperationError "Transmit buffer full", any other OSError
  (ENOBUFS: the interface's queue is full; ENETDOWN) its "Failed to transmit: ..." with the errno.
- anything else (python-can's virtual bus, other interfaces, a SocketcanBus on every interface, a subclass
  with its own send): python-can's `bus.send(msg, timeout=0.0)` with one can.Message per arbitration id,
  reused (a bus's send() has encoded the frame when it returns: python-can's contract; its virtual bus
  deep-copies it).

`many_transmitter(bus)` picks, once per bus beside it, a way to send the tick's frames in one call,
`send_many(frames, is_fd, bitrate_switch)` for frames [(arbitration_id, data), ...] in their order, or None
where the bus has none (then the link sends frame by frame through `transmitter`):

- a bus that offers `send_many(frames, is_fd, bitrate_switch)` with the contract below: that method
  (amrd.io.can.multi.MultiBus: each bus's frames in one call, its routing, echo record and error naming).
- a bus that offers `send_raw_many(frames, is_fd, bitrate_switch)` and `raw_many_batch` (the hil's SocketBus:
  up to raw_many_batch frames in one datagram, which goes whole or not at all): calls of at most
  raw_many_batch frames, a failed call's frames each failed with its error, the next call tried.
- python-can's SocketcanBus bound to one interface (the robot), where amrd.io.can.heldio has sendmmsg: one
  sendmmsg(2) of the records `socketcan_frame` builds (MSG_DONTWAIT, the interpreter lock held); without
  heldio's sendmmsg, a loop of `socketcan_sender`.

The contract of every `send_many`: every frame is tried, in order; it returns None when every frame went out,
else raises `SendManyError` whose `failures` are (index in frames, the exception sending that frame alone
raised), in index order, one per frame that did not go out; every other frame went out once. The link counts
each frame as sent or failed from that, as it counts the frames it sends one by one. On SocketCAN a
sendmmsg that stops at frame k (the kernel sent k, its error for frame k is lost) is followed by a sendmmsg
from frame k, whose failure on its first frame is that frame's error (EAGAIN: "Transmit buffer full", any
other errno "Failed to transmit: ..."), then one from frame k + 1: at most len(frames) calls, one when all go.

While the link writes a trace it sends python-can Messages itself (the trace logs them): no transmitter.
"""
from __future__ import annotations

import socket
import struct

import can

from amrd.io.can import heldio
from amrd.io.can.fastrx import socketcan_socket

__all__ = ["SendManyError", "looped_sender", "many_transmitter", "message_sender", "socketcan_frame",
           "socketcan_many_sender", "socketcan_sender", "transmitter"]

CANFD_BRS = 0x01
CANFD_FDF = 0x04  # python-can sets it on every FD frame it builds
CAN_MAX_DLEN = 8
CANFD_MTU = 72  # struct canfd_frame
CANFD_MAX_DLEN = 64
_HEADER = struct.Struct("=IBB1xB")  # can_id, len, flags, len8_dlc (python-can's CAN_FRAME_HEADER_STRUCT)
_pack_header = _HEADER.pack
#: data length -> the frame's length field (the smallest CAN FD length that holds it: python-can's rule)
_FD_LEN = tuple(min(k for k in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64) if k >= n) for n in range(65))
_DONTWAIT = int(socket.MSG_DONTWAIT)
CAN_MTU = 16  # struct can_frame
#: the most frames one sendmmsg sends (a tick has at most 17: 16 Commands and the Sync)
MANY_BATCH = 64


class SendManyError(can.CanOperationError):
    """Some frames of a send_many did not go out: `failures`, (index in the frames, the exception a send of that
    frame alone raised) per frame that did not, in index order; every other frame went out. Its message: the
    first failure's."""

    def __init__(self, failures):
        self.failures = tuple(failures)
        k, e = self.failures[0]
        super().__init__(f"{len(self.failures)} frames not sent, the first (frame {k}): {type(e).__name__}: {e}")


def transmitter(bus):
    """`tx(arbitration_id, data, is_fd, bitrate_switch)` for `bus`, chosen once: the bus's `send_raw`, SocketCAN's
    raw socket, else python-can's send with a reused Message per id."""
    raw = getattr(bus, "send_raw", None)
    if callable(raw):
        return raw
    sock = socketcan_socket(bus)
    if sock is not None and getattr(bus, "channel", "") and _plain_send(bus):
        return socketcan_sender(sock)
    return message_sender(bus)


def many_transmitter(bus):
    """`send_many(frames, is_fd, bitrate_switch)` for `bus`, chosen once (the module's doc), or None where the bus
    sends frame by frame only."""
    many = getattr(bus, "send_many", None)
    if callable(many):
        return many
    raw_many = getattr(bus, "send_raw_many", None)
    batch = getattr(bus, "raw_many_batch", 0)
    if callable(raw_many) and isinstance(batch, int) and batch > 0:
        return datagram_many_sender(raw_many, batch, getattr(bus, "send_raw", None))
    sock = socketcan_socket(bus)
    if sock is not None and getattr(bus, "channel", "") and _plain_send(bus):
        return socketcan_many_sender(sock)
    return None


def looped_sender(tx):
    """`send_many` through the one-frame transmitter `tx`: each frame by itself, in order."""

    def send_many(frames, is_fd: bool, brs: bool) -> None:
        failures = None
        for k, (arb, data) in enumerate(frames):
            try:
                tx(arb, data, is_fd, brs)
            except Exception as e:  # every frame is tried
                if failures is None:
                    failures = []
                failures.append((k, e))
        if failures:
            raise SendManyError(failures)

    return send_many


def datagram_many_sender(raw_many, batch: int, single=None):
    """`send_many` through a bus's `send_raw_many` that sends up to `batch` frames whole or not at all (one frame
    through `single`, the bus's send_raw, where it has one)."""

    def send_many(frames, is_fd: bool, brs: bool) -> None:
        n = len(frames)
        if n == 1 and single is not None:
            try:
                return single(frames[0][0], frames[0][1], is_fd, brs)
            except Exception as e:
                raise SendManyError([(0, e)]) from None
        if n <= batch:
            try:
                raw_many(frames, is_fd, brs)
                return
            except Exception as e:
                raise SendManyError([(k, e) for k in range(n)]) from None
        failures = []
        for start in range(0, n, batch):
            part = frames[start:start + batch]
            try:
                raw_many(part, is_fd, brs)
            except Exception as e:  # this call's frames did not go; the next call is tried
                failures.extend((start + k, e) for k in range(len(part)))
        if failures:
            raise SendManyError(failures)

    return send_many


def _plain_send(bus) -> bool:
    """Whether `bus` sends as python-can's SocketcanBus does (not a subclass with a send of its own)."""
    from can.interfaces.socketcan import SocketcanBus

    return type(bus).send is SocketcanBus.send


def message_sender(bus):
    """python-can's send: one can.Message per arbitration id, its data replaced each send (no copy: the
    immutable payload as is)."""
    msgs: dict = {}
    send = bus.send

    def tx(arb: int, data: bytes, is_fd: bool, brs: bool) -> None:
        m = msgs.get(arb)
        if m is None or m.is_fd != is_fd or m.bitrate_switch != brs:
            m = msgs[arb] = can.Message(arbitration_id=arb, is_extended_id=False, dlc=len(data), is_fd=is_fd,
                                        bitrate_switch=brs)
        m.data = data
        m.dlc = len(data)
        send(m, timeout=0.0)

    return tx


def socketcan_frame(arb: int, data: bytes, is_fd: bool, brs: bool) -> bytes:
    """The struct can_frame / canfd_frame python-can's SocketcanBus writes for a standard-id data frame with
    `data` (its dlc the data's length)."""
    n = len(data)
    if is_fd:
        return _pack_header(arb, _FD_LEN[n], CANFD_FDF | (CANFD_BRS if brs else 0), n) + data.ljust(CANFD_MAX_DLEN, b"\0")
    return _pack_header(arb, _FD_LEN[n], CANFD_BRS if brs else 0, n) + data.ljust(CAN_MAX_DLEN, b"\0")


def socketcan_sender(sock):
    """`tx` on a SocketCAN raw socket (python-can's SocketcanBus's, or any object with its send); a real socket
    is written with the interpreter lock held (amrd.io.can.heldio)."""
    if type(sock) is socket.socket and heldio.available():  # not a subclass with its own send
        send = heldio.HeldSocket(sock, CANFD_MTU).send
    else:
        py_send = sock.send

        def send(cf):
            return py_send(cf, _DONTWAIT)
    frame = socketcan_frame

    def tx(arb: int, data: bytes, is_fd: bool, brs: bool) -> None:
        cf = frame(arb, data, is_fd, brs)
        try:
            sent = send(cf)
        except BlockingIOError:
            raise can.CanOperationError("Transmit buffer full") from None
        except OSError as e:
            raise can.CanOperationError(f"Failed to transmit: {e.strerror}", e.errno) from e
        if sent != len(cf):  # python-can retries the rest while its timeout lasts: 0 here
            raise can.CanOperationError("Transmit buffer full")

    return tx


def _tx_error(e: OSError) -> can.CanOperationError:
    """python-can's error for a failed send on its raw socket (as socketcan_sender raises it)."""
    if isinstance(e, BlockingIOError):
        return can.CanOperationError("Transmit buffer full")
    return can.CanOperationError(f"Failed to transmit: {e.strerror}", e.errno)


def socketcan_many_sender(sock):
    """`send_many` on a SocketCAN raw socket: one sendmmsg(2) of the frames' records with the interpreter lock
    held (amrd.io.can.heldio), continued after a frame the kernel refused (the module's doc); a loop of
    socketcan_sender where heldio has no sendmmsg or `sock` is not a plain socket."""
    if type(sock) is not socket.socket or not heldio.sendmany_available():
        return looped_sender(socketcan_sender(sock))
    held = heldio.HeldSocket(sock, CANFD_MTU, batch=MANY_BATCH)
    sendmany = held.sendmany
    frame = socketcan_frame
    single = socketcan_sender(sock)
    one = looped_sender(single)  # one frame, or more than one sendmmsg takes: frame by frame

    def send_many(frames, is_fd: bool, brs: bool) -> None:
        n = len(frames)
        if n == 1:  # a send costs less than a sendmmsg of one
            try:
                return single(frames[0][0], frames[0][1], is_fd, brs)
            except Exception as e:
                raise SendManyError([(0, e)]) from None
        if n > MANY_BATCH:
            return one(frames, is_fd, brs)
        data = b"".join([frame(arb, d, is_fd, brs) for arb, d in frames])
        size = CANFD_MTU if is_fd else CAN_MTU
        failures = None
        start = 0
        while start < n:  # once when all go; else from the frame the kernel stopped at, its own error if it fails
            try:
                sent = sendmany(data, size, n, start)
            except OSError as e:
                sent, err = 0, _tx_error(e)
            else:
                if sent == n:  # the common case: every frame in one call
                    return None
                err = can.CanOperationError("Transmit buffer full") if sent <= 0 else None
            if err is not None:
                if failures is None:
                    failures = []
                failures.append((start, err))
                sent = 1
            start += sent
        if failures:
            raise SendManyError(failures)
        return None

    return send_many
