"""The stand-in CAN bus between two processes: two python-can bus objects joined by an unnamed AF_UNIX
socket pair. `amrd bench` bridges its stand-in plant's process through it; the HIL's nodes' process
(`amr-hil run --nodes process`) talks to the daemon over it where there is no vcan.

Each process holds one end (`SocketBus`; the child gets its end by `pass_fds`), and every frame one end
sends is received by the other, once (no echo of a bus's own frames, as a SocketCAN socket without
CAN_RAW_RECV_OWN_MSGS). The socket has no name and no address: nothing outside the two processes can reach
it (loopback-only by construction; never python-can's udp_multicast). SOCK_SEQPACKET keeps one frame per
datagram, so a reader never sees half a frame.

A record: the sender's `time.time()` when it sent the frame (the receiver's `msg.timestamp`, so ages
measured on the receiving side include the hop between the processes), the arbitration id, flags (error /
extended / remote / FD / bit-rate switch), the data length and up to 64 data bytes.

`SocketBus.send_raw()` is the CAN link's fast send path (amrd.io.can.fasttx: the record of a standard-id data
frame without a can.Message) and `SocketBus.recv_nowait()` its fast receive path (amrd.io.can.fastrx): one non-blocking read,
no poll, and a light amrd.io.can.fastrx.RxFrame for a plain standard-id data frame (classic or FD; a
can.Message, as recv gives, for the rest).
"""
from __future__ import annotations

import select
import socket
import struct
import time

import can

from amrd.io.can import heldio
from amrd.io.can.fastrx import RxFrame

_HDR = struct.Struct("<dIBB")  # send time [UNIX s], arbitration id, flags, data length
_ERR, _EXT, _RTR, _FD, _BRS = 1, 2, 4, 8, 16
_HDR_SIZE = _HDR.size
MAX_RECORD = _HDR.size + 64
MAX_BATCH = 32  # records in one datagram at most (`send_raw_many`)
MAX_DATAGRAM = MAX_BATCH * MAX_RECORD
_DONTWAIT = int(socket.MSG_DONTWAIT)  # a plain int: the flag enum costs a Python-level conversion per send

BUFFER_BYTES = 1 << 20  # asked for each end (the kernel caps it at net.core.wmem_max / rmem_max)


def socket_pair() -> tuple[socket.socket, socket.socket]:
    """Two connected ends; give one to each process (the child's by `pass_fds`). The buffers hold a stall
    of the reader of a few hundred ms without losing frames (the kernel's default holds ~200 records)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (a, b):
        for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, BUFFER_BYTES)
            except OSError:
                pass
    return a, b


def pack(m: can.Message, stamp: float) -> bytes:
    flags = ((_ERR if m.is_error_frame else 0) | (_EXT if m.is_extended_id else 0) | (_RTR if m.is_remote_frame else 0)
             | (_FD if m.is_fd else 0) | (_BRS if m.bitrate_switch else 0))
    data = bytes(m.data or b"")
    return _HDR.pack(stamp, m.arbitration_id, flags, len(data)) + data


def unpack(rec: bytes, off: int = 0) -> can.Message:
    """The record at `off` of a datagram as a can.Message."""
    stamp, arb, flags, n = _HDR.unpack_from(rec, off)
    off += _HDR_SIZE
    return can.Message(timestamp=stamp, arbitration_id=arb, data=rec[off:off + n],
                       is_extended_id=bool(flags & _EXT), is_error_frame=bool(flags & _ERR),
                       is_remote_frame=bool(flags & _RTR), is_fd=bool(flags & _FD),
                       bitrate_switch=bool(flags & _BRS), is_rx=True, channel="xproc")


class SocketBus(can.BusABC):
    """One end of the pair as a python-can bus. `recv(timeout)` blocks in poll(2) (no GIL held while waiting);
    `send` writes one datagram (a full socket buffer waits at most `timeout`, then raises CanOperationError)."""

    receive_own_messages = False  # the other end's frames only (the CAN link needs no echo filter)
    raw_many_batch = MAX_BATCH  # send_raw_many of at most this many frames: one datagram, whole or not at all

    def __init__(self, sock: socket.socket, channel: str = "xproc", **kwargs):
        self.sock = sock
        self.channel_info = f"socket pair end fd {sock.fileno()}"
        self._poll = select.poll()
        self._poll.register(sock.fileno(), select.POLLIN)
        self.sent = self.received = 0
        self._rest = None  # a datagram of several records (`send_raw_many`) not yet read to its end
        self._off = 0  # where its next record starts
        # non-blocking reads and writes that keep the interpreter lock (amrd.io.can.heldio)
        self._take, self._put = heldio.nonblocking(sock, MAX_DATAGRAM)
        super().__init__(channel=channel, **kwargs)

    def _recv_internal(self, timeout):
        if self._rest is not None:  # the records of a datagram already read come first
            return self._next_record(), False
        ms = -1 if timeout is None else max(0, int(timeout * 1000.0 + 0.999))
        if not self._poll.poll(ms):
            return None, False
        try:
            rec = self.sock.recv(MAX_DATAGRAM, _DONTWAIT)
        except BlockingIOError:
            return None, False
        except OSError as e:
            raise can.CanOperationError(f"cross-process bus: receive failed: {e}") from None
        if not rec:  # the other end closed
            raise can.CanOperationError("cross-process bus: the other process closed its end")
        self.received += 1
        end = _HDR_SIZE + rec[_HDR_SIZE - 1]
        if len(rec) > end:  # more records follow in this datagram
            self._rest, self._off = rec, end
        return unpack(rec), False

    def _next_record(self):
        """The next record of the datagram being read, as recv_nowait() gives it (RxFrame or can.Message)."""
        rec, off = self._rest, self._off
        stamp, arb, flags, n = _HDR.unpack_from(rec, off)
        start = off + _HDR_SIZE
        end = start + n
        if len(rec) > end:
            self._off = end
        else:
            self._rest = None
        self.received += 1
        if not flags:
            return RxFrame(stamp, arb, n, rec[start:end], "xproc")
        if flags & _FD and not flags & (_ERR | _EXT | _RTR):
            return RxFrame(stamp, arb, n, rec[start:end], "xproc", True, bool(flags & _BRS))
        return unpack(rec, off)

    def recv_nowait(self):
        """The next frame waiting or None, without waiting (the CAN link's fast path, amrd.io.can.fastrx):
        an RxFrame for a standard-id data frame (classic, or FD with or without bit-rate switch), the
        can.Message recv() would give for the rest; the same errors as recv()."""
        if self._rest is not None:  # the records of a datagram already read come first
            return self._next_record()
        try:
            rec = self._take()
        except OSError as e:
            raise can.CanOperationError(f"cross-process bus: receive failed: {e}") from None
        if rec is None:
            return None
        if not rec:  # the other end closed
            raise can.CanOperationError("cross-process bus: the other process closed its end")
        self.received += 1
        stamp, arb, flags, n = _HDR.unpack_from(rec)
        end = _HDR_SIZE + n
        if len(rec) > end:  # more records follow in this datagram
            self._rest, self._off = rec, end
        if not flags:
            return RxFrame(stamp, arb, n, rec[_HDR_SIZE:end], "xproc")
        if flags & _FD and not flags & (_ERR | _EXT | _RTR):
            return RxFrame(stamp, arb, n, rec[_HDR_SIZE:end], "xproc", True, bool(flags & _BRS))
        return unpack(rec)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._send_record(pack(msg, time.time()), timeout)

    def send_raw(self, arbitration_id: int, data: bytes, is_fd: bool = False, bitrate_switch: bool = False) -> None:
        """A standard-id data frame without a can.Message (the CAN link's fast send path, amrd.io.can.fasttx): the
        record send(Message(...), timeout=0.0) writes, with its errors."""
        rec = _HDR.pack(time.time(), arbitration_id, (_FD if is_fd else 0) | (_BRS if bitrate_switch else 0),
                        len(data)) + data
        try:
            self._put(rec)
        except OSError:  # a full buffer or a failed send: as send() handles them
            self._send_record(rec, 0.0)
            return
        self.sent += 1

    def send_raw_many(self, frames, is_fd: bool = False, bitrate_switch: bool = False) -> None:
        """Standard-id data frames [(arbitration id, data), ...] in this order, as many send_raw() would send them,
        in one datagram per MAX_BATCH (one socket call; the receiver reads them one by one, in order, each
        stamped with the time of the call); the errors of send_raw()."""
        flags = (_FD if is_fd else 0) | (_BRS if bitrate_switch else 0)
        stamp = time.time()
        pack_hdr = _HDR.pack
        for k in range(0, len(frames), MAX_BATCH):
            part = frames[k:k + MAX_BATCH] if len(frames) > MAX_BATCH else frames
            rec = b"".join([pack_hdr(stamp, arb, flags, len(data)) + data for arb, data in part])
            try:
                self._put(rec)
            except OSError:  # a full buffer or a failed send: as send() handles them
                self._send_record(rec, 0.0)
                self.sent += len(part) - 1
                continue
            self.sent += len(part)

    def _send_record(self, rec: bytes, timeout: float | None) -> None:
        try:
            self.sock.send(rec, socket.MSG_DONTWAIT)
        except BlockingIOError:
            _, w, _ = select.select([], [self.sock], [], 0.0 if timeout is None else timeout)
            if not w:
                raise can.CanOperationError("cross-process bus: the other process is not reading (buffer full)") from None
            self.sock.send(rec)
        except OSError as e:
            raise can.CanOperationError(f"cross-process bus: send failed: {e}") from None
        self.sent += 1

    def fileno(self) -> int:
        return self.sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self.sock.close()
        except OSError:
            pass
