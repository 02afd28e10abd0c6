"""The CAN link's receive fast path: "the next frame waiting, or None", without blocking, chosen once per bus.

python-can's `BusABC.recv(timeout=0.0)` costs several microseconds per frame before the link sees it (a
select / poll of the socket, the software filter check, a log call, a full can.Message); the drain reads
every frame of every tick through it. `reader(bus)` picks, once (when the link first reads the bus), a
cheaper way to take one frame from it:

- a bus that offers `recv_nowait()` (duck typing: the method is the contract): that method. The hil's
  cross-process bus and its age tap, and amrd.io.can.multi.MultiBus (per-bus readers, its echo filter and
  channel names), offer it.
- python-can's SocketcanBus (the robot): its raw socket read without blocking, the struct can_frame /
  canfd_frame and the kernel's SO_TIMESTAMPNS stamp parsed as python-can's socketcan `capture_message`
  parses them (`socketcan_frame`), into an `RxFrame`. With the held calls (amrd.io.can.heldio) and the C
  library's recvmmsg, the frames waiting are taken in one system call (up to heldio.BATCH, with their
  stamps: `batched_reader`) and handed out one a take(): a tick of paper-n8's 24 frames is two calls (the
  frames, then the one that finds none) instead of 25 recvmsg. What a drain leaves in the batch (its
  wall-time budget ran out) comes first at its next take(), in order; a record that does not parse raises at
  its turn and the next take() goes on with the record after it. The stamps are the kernel's, so the feedback
  age (amrd.io.can.rx) is the same. Without recvmmsg, or AMRD_HELD_BATCH=0: one held recvmsg a frame;
  without the held calls (AMRD_HELD_IO=0), a subclass of socket.socket or a bus on every interface: Python's
  `recvmsg(MSG_DONTWAIT)`.
- anything else (python-can's virtual bus, other interfaces), a bus with software filters set
  (`bus.filters`: python-can applies them in recv), and every bus while the link writes a trace (the
  trace logs python-can Messages): `bus.recv(timeout=0.0)` as before.

`RxFrame` is what the fast readers return for the common frame, a standard-id data frame: a __slots__
object with the attributes of a can.Message the link reads (arbitration_id, data as bytes, dlc, is_fd,
bitrate_switch, error_state_indicator, timestamp, channel; is_error_frame, is_remote_frame, is_extended_id
False and is_rx True by class). Everything else (error frames, remote frames, extended ids, a classic frame
with a raw DLC above 8, an FD length that is not a DLC length, a local frame: MSG_DONTROUTE) is a real
can.Message, built by python-can's own dissect_can_frame from the bytes read: the same fields python-can's
recv would have given. A read shorter than the frame header is a CanOperationError.

Cost per frame of taking it (CPU, loaded host; docs/performance.md §The CAN receive path): SocketCAN
7.1 -> 3.3 us (python-can's SocketcanBus recv -> this parser, `amrd bench` rx_us_per_frame); the hil's
SocketBus 4.4 -> 2.1 us (its raw non-blocking read is ~1.4), two of them as a MultiBus 7.0 -> 2.9. Later, in
one run (`amrd.bench.rx.bench_rx`, classic, 24 frames): python-can's recv 9.1-9.9 us, one held recvmsg a frame
5.1-5.8, batched 2.8-3.1 (0.52-0.55 of one a frame); the drain of them 11.1-12.0 -> 6.8-7.6 -> 4.2-4.8 (FD:
take 0.58-0.59, drain 0.66-0.68 of one a frame).
"""
from __future__ import annotations

import collections
import functools
import socket
import struct

import can

from amrd.io.can import heldio

__all__ = ["RxFrame", "batched_reader", "reader", "socketcan_frame", "socketcan_reader"]

# linux/can.h
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_SFF_MASK = 0x000007FF
CAN_EFF_MASK = 0x1FFFFFFF
CANFD_BRS = 0x01
CANFD_ESI = 0x02
CAN_MTU = 16
CANFD_MTU = 72
_SO_TIMESTAMPNS = heldio.SO_TIMESTAMPNS  # asm-generic/socket.h (python-can's socketcan sets it on its socket)
_HEADER = struct.Struct("=IBB1xB")  # can_id, len, flags (FD), len8_dlc (classic)
_TIMESPEC = struct.Struct("@ll")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0
#: the data lengths a frame can have (python-can's can.util.CAN_FD_DLC)
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
# plain ints (socket's MSG_* are enum flags: `&` with one is a Python-level call per frame)
_DONTROUTE = int(socket.MSG_DONTROUTE)
_DONTWAIT = int(socket.MSG_DONTWAIT)
_SOL_SOCKET = int(socket.SOL_SOCKET)
_unpack_header = _HEADER.unpack_from
_unpack_timespec = _TIMESPEC.unpack_from


class RxFrame:
    """A received standard-id data frame with the attributes of a can.Message the CAN link reads."""

    __slots__ = ("timestamp", "arbitration_id", "dlc", "data", "channel", "is_fd", "bitrate_switch",
                 "error_state_indicator")
    is_error_frame = False
    is_remote_frame = False
    is_extended_id = False
    is_rx = True

    def __init__(self, timestamp: float, arbitration_id: int, dlc: int, data: bytes, channel=None,
                 is_fd: bool = False, bitrate_switch: bool = False, error_state_indicator: bool = False):
        self.timestamp = timestamp
        self.arbitration_id = arbitration_id
        self.dlc = dlc
        self.data = data
        self.channel = channel
        self.is_fd = is_fd
        self.bitrate_switch = bitrate_switch
        self.error_state_indicator = error_state_indicator

    def __repr__(self) -> str:
        return (f"RxFrame(timestamp={self.timestamp!r}, arbitration_id=0x{self.arbitration_id:X}, dlc={self.dlc}, "
                f"data={self.data.hex()}, channel={self.channel!r}, is_fd={self.is_fd})")


def reader(bus, traced: bool = False):
    """The bus's way to take the next frame waiting without blocking (a callable returning a frame or None),
    chosen once: `recv_nowait` where the bus offers it, SocketCAN's raw socket, else python-can's recv."""
    slow = functools.partial(bus.recv, 0.0)
    if traced or getattr(bus, "filters", None):
        return slow
    nowait = getattr(bus, "recv_nowait", None)
    if callable(nowait):
        return nowait
    sock = socketcan_socket(bus)
    if sock is not None:
        return socketcan_reader(sock, bus.channel)
    return slow


def socketcan_socket(bus):
    """The raw CAN socket of python-can's SocketcanBus (None: another bus)."""
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:  # pragma: no cover - python-can always ships it; a platform may refuse to import it
        return None
    sock = getattr(bus, "socket", None) if isinstance(bus, SocketcanBus) else None
    if isinstance(sock, socket.socket) and getattr(socket, "AF_CAN", None) == sock.family:
        return sock
    return None


def socketcan_reader(sock, channel, batched: bool = True):
    """`take()` on a SocketCAN raw socket (python-can's SocketcanBus's; or any object with its recvmsg):
    the next frame or None; an OSError is python-can's CanOperationError, as its recv raises it. A real
    socket of a bus bound to one interface is read with the interpreter lock held (amrd.io.can.heldio):
    `batched` (and recvmmsg there), the frames waiting in one system call, handed out one by one
    (`batched_reader`); else one recvmsg a frame."""
    own = channel or None  # python-can names the frames of a bus on every interface ("") by their interface
    if own is not None and type(sock) is socket.socket and heldio.available():  # not a subclass with its own recvmsg
        if batched and heldio.batch_available():
            return batched_reader(heldio.HeldBatch(sock, CANFD_MTU, _ANCILLARY, heldio.BATCH), own)
        return _held_reader(heldio.HeldSocket(sock, CANFD_MTU, _ANCILLARY), own)
    recvmsg = sock.recvmsg
    flags = _DONTWAIT

    def take():
        try:
            cf, anc, msg_flags, addr = recvmsg(CANFD_MTU, _ANCILLARY, flags)
        except BlockingIOError:
            return None
        except OSError as e:
            raise can.CanOperationError(f"Error receiving: {e.strerror}", e.errno) from e
        return socketcan_frame(cf, anc, msg_flags, own if own is not None else (addr[0] if isinstance(addr, tuple) else addr))

    return take


def _held_reader(held, channel):
    """`take()` through held recvmsg calls: the frames and errors of socketcan_reader's."""
    recvmsg = held.recvmsg

    def take():
        try:
            got = recvmsg()
        except OSError as e:
            raise can.CanOperationError(f"Error receiving: {e.strerror}", e.errno) from e
        if got is None:
            return None
        return socketcan_frame(got[0], got[1], got[2], channel)

    return take


def batched_reader(batch, channel):
    """`take()` through `batch.recvmmsg_stamped()` (amrd.io.can.heldio.HeldBatch: the records waiting, [(frame
    bytes, the stamp or the ancillary data, msg_flags)], [] when none): the frames and errors of
    socketcan_reader's, in its order. The
    records of one call wait here and are parsed one per take() (a parse error is that frame's, the next
    take() goes on with the record after it); a drain that stops with records left finds them first at its
    next take(); an empty store is refilled by one call, which finding nothing is None."""
    recvmmsg = batch.recvmmsg_stamped
    waiting = collections.deque()
    popleft, extend = waiting.popleft, waiting.extend
    frame = socketcan_frame

    def take():
        if not waiting:
            try:
                got = recvmmsg()
            except OSError as e:
                raise can.CanOperationError(f"Error receiving: {e.strerror}", e.errno) from e
            if not got:
                return None
            extend(got)
        cf, anc, msg_flags = popleft()
        return frame(cf, anc, msg_flags, channel)

    take.waiting = waiting  # the records taken from the socket and not yet handed out (tests, the bench)
    return take


def socketcan_frame(cf: bytes, anc, msg_flags: int, channel):
    """One struct can_frame / canfd_frame (`cf`) and its ancillary data (`anc`: the kernel's SO_TIMESTAMPNS
    timespec; or that stamp read already, float seconds) as python-can's capture_message makes them into a
    message: an RxFrame for a standard-id data frame of a plain length received from another socket, a
    can.Message for the rest. Raises
    can.CanOperationError for a stamp out of range (as python-can does) and a read shorter than the header."""
    if anc.__class__ is float:  # the stamp, read already (heldio.HeldBatch.recvmmsg_stamped)
        ts = anc
    else:
        ts = 0.0
        for level, kind, payload in anc:
            if kind == _SO_TIMESTAMPNS and level == _SOL_SOCKET:
                sec, nsec = _unpack_timespec(payload)
                if nsec >= 1e9:
                    raise can.CanOperationError(f"Timestamp nanoseconds field was out of range: {nsec} not less than 1e9")
                ts = sec + nsec * 1e-9
    size = len(cf)
    if size < 8:
        raise can.CanOperationError(f"Error receiving: a short CAN frame of {size} bytes")
    can_id, n, fd_flags, len8 = _unpack_header(cf)
    if not can_id & 0xE0000000 and n in _FD_LENGTHS and size >= 8 + n and not msg_flags & _DONTROUTE:
        if size == CANFD_MTU:
            return RxFrame(ts, can_id, n, cf[8:8 + n], channel, True, bool(fd_flags & CANFD_BRS),
                           bool(fd_flags & CANFD_ESI))
        if n < 8 or not 8 < len8 <= 15:
            return RxFrame(ts, can_id & CAN_SFF_MASK, n, cf[8:8 + n], channel)
    return _python_can_message(cf, ts, msg_flags, channel)


def _python_can_message(cf: bytes, ts: float, msg_flags: int, channel) -> can.Message:
    """The frame as python-can's capture_message builds it (its own dissect_can_frame)."""
    from can.interfaces.socketcan.socketcan import dissect_can_frame

    can_id, dlc, fd_flags, data = dissect_can_frame(cf)
    ext = bool(can_id & CAN_EFF_FLAG)
    return can.Message(timestamp=ts, channel=channel, arbitration_id=can_id & (CAN_EFF_MASK if ext else CAN_SFF_MASK),
                       is_extended_id=ext, is_remote_frame=bool(can_id & CAN_RTR_FLAG),
                       is_error_frame=bool(can_id & CAN_ERR_FLAG), is_fd=len(cf) == CANFD_MTU,
                       is_rx=not msg_flags & _DONTROUTE,
                       bitrate_switch=bool(fd_flags & CANFD_BRS), error_state_indicator=bool(fd_flags & CANFD_ESI),
                       dlc=dlc, data=data)
