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

While the link writes a trace it sends python-can Messages itself (the trace logs them): no transmitter.
"""
from __future__ import annotations

import socket
import struct

import can

from amrd.io.can import heldio
from amrd.io.can.fastrx import socketcan_socket

__all__ = ["message_sender", "socketcan_frame", "socketcan_sender", "transmitter"]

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
