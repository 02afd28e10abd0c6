"""Non-blocking socket calls that keep the interpreter lock: the tick's CAN I/O without a lock hand-over.

Why: every call of Python's `socket.recv` / `send` / `recvmsg` releases the interpreter lock around the
system call, even with MSG_DONTWAIT, where the call cannot block. A thread waiting for the lock (a zenoh
callback with a pose, the telemetry thread, any thread of a HIL or a monitor in the process) takes it at
that moment, and the control thread, back from a call of a few microseconds, waits for it: at least until
the switch interval (realtime.switch_interval_s) makes the other thread drop it, and for as long as the
other thread is descheduled while it holds it (another CPU's load: milliseconds). A tick made one call per
frame received and per frame sent (30-40 a tick on two buses; the tick's sends are now one call per bus,
amrd.io.can.fasttx.many_transmitter), so the read and write phases, not the supervise phase that makes none,
carried most of the long ticks (docs/performance.md §The tick's system calls and the interpreter lock).

How: the same libc calls through `ctypes.PyDLL`, whose foreign calls keep the lock held. That is right only
for a call that cannot block: every call here passes MSG_DONTWAIT, so the lock is held for the system
call's own microseconds and the tick hands the lock over only where it means to (its sleep).

  HeldSocket(sock, size).recv()      -> bytes | None       one datagram / frame, None when none waits
  HeldSocket(sock, size).send(data) -> int                 raises BlockingIOError / OSError as socket.send
  HeldSocket(sock, size).recvmsg(n)  -> (data, ancillary, msg_flags) | None: socket.recvmsg's first three
                                        (the ancillary data as [(level, type, bytes)]), None when none waits
  HeldBatch(sock, size, control).recvmmsg() -> [(data, ancillary, msg_flags), ...]: every datagram waiting,
                                        at most BATCH, in one recvmmsg(2); [] when none waits
  HeldBatch(...).recvmmsg_stamped()  -> the same, but a datagram whose control data is the kernel's
                                        SO_TIMESTAMPNS stamp alone has the stamp (float seconds) for its ancillary
  HeldSocket(sock, size, batch=n).sendmany(data, size, count, start) -> int: sendmmsg(2) of the datagrams
                                        start..count-1 of `data` (count records of `size` bytes end to end):
                                        how many went out (at least 1), or BlockingIOError / OSError for the
                                        first as send raises them (`sendmany_available()`: the C library's
                                        sendmmsg is there; where it is not, `batch` is 0)

HeldBatch's buffers (BATCH struct mmsghdr, their iovecs, data and control areas) are made once; a call copies
the headers' pristine image back (one buffer copy: the kernel writes each msg_controllen it used), makes the one
system call, and reads the lengths, flags and control-message headers of all the datagrams received with one
struct unpack each (no ctypes object per datagram).

`available()` says whether the process's C library offers them (Linux's does); where it does not, callers
keep Python's socket calls. AMRD_HELD_IO=0 in the environment turns them off (the A/B of the bench);
`batch_available()` says whether HeldBatch is there too (AMRD_HELD_BATCH=0 turns it alone off: the callers
take one datagram a call)."""
from __future__ import annotations

import ctypes
import errno
import os
import socket
import struct

__all__ = ["BATCH", "HeldBatch", "HeldSocket", "available", "batch_available"]

_DONTWAIT = int(socket.MSG_DONTWAIT)
_SOL_SOCKET = int(socket.SOL_SOCKET)
_AGAIN = frozenset((errno.EAGAIN, errno.EWOULDBLOCK))


class _Iovec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _Msghdr(ctypes.Structure):  # struct msghdr (Linux, glibc and musl alike on 64- and 32-bit)
    _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32),
                ("msg_iov", ctypes.POINTER(_Iovec)), ("msg_iovlen", ctypes.c_size_t),
                ("msg_control", ctypes.c_void_p), ("msg_controllen", ctypes.c_size_t),
                ("msg_flags", ctypes.c_int)]


class _Cmsghdr(ctypes.Structure):  # struct cmsghdr's header; its data follows, aligned to size_t
    _fields_ = [("cmsg_len", ctypes.c_size_t), ("cmsg_level", ctypes.c_int), ("cmsg_type", ctypes.c_int)]


class _Mmsghdr(ctypes.Structure):  # struct mmsghdr: a msghdr and the length recvmmsg received / sendmmsg sent
    _fields_ = [("msg_hdr", _Msghdr), ("msg_len", ctypes.c_uint)]


_CMSG_ALIGN = ctypes.sizeof(ctypes.c_size_t)
_CMSG_HDR = ctypes.sizeof(_Cmsghdr)
#: the most datagrams one HeldBatch.recvmmsg takes (a tick of paper-n8 is 16-24 frames a bus)
BATCH = 32
#: asm-generic/socket.h: the kernel's receive stamp as a struct timespec (python-can's socketcan sets it)
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.calcsize("@ll")
_STAMP_LEN = _CMSG_HDR + _TIMESPEC  # CMSG_LEN(sizeof(struct timespec))


def _load():
    if os.environ.get("AMRD_HELD_IO", "1") == "0":
        return None
    try:
        libc = ctypes.PyDLL(None, use_errno=True)  # PyDLL: the interpreter lock stays held during the call
        recv, send, recvmsg = libc.recv, libc.send, libc.recvmsg
    except (OSError, AttributeError):
        return None
    # no argtypes: the arguments are passed as ctypes objects made once (an argtypes conversion per call
    # would double the call's cost); only the result's type is declared
    for f in (recv, send, recvmsg):
        f.restype = ctypes.c_ssize_t
    recvmmsg = getattr(libc, "recvmmsg", None)  # Linux's (glibc, musl); None: HeldBatch is not available
    if os.environ.get("AMRD_HELD_BATCH", "1") == "0":
        recvmmsg = None
    if recvmmsg is not None:
        recvmmsg.restype = ctypes.c_int
    sendmmsg = getattr(libc, "sendmmsg", None)  # glibc >= 2.14, musl; None: no HeldSocket.sendmany
    if sendmmsg is not None:
        sendmmsg.restype = ctypes.c_int
    return recv, send, recvmsg, recvmmsg, sendmmsg


_CALLS = _load()


def available() -> bool:
    """Whether the held calls are there (a C library with recv / send / recvmsg, and not AMRD_HELD_IO=0)."""
    return _CALLS is not None


def batch_available() -> bool:
    """Whether HeldBatch is there: the held calls and the C library's recvmmsg."""
    return _CALLS is not None and _CALLS[3] is not None


def sendmany_available() -> bool:
    """Whether HeldSocket.sendmany is there too (the C library has sendmmsg)."""
    return _CALLS is not None and _CALLS[4] is not None


class HeldSocket:
    """`sock`'s non-blocking receive and send with the interpreter lock held. `size`: the largest datagram or
    frame read (a longer one is cut, as socket.recv(size) cuts it); `control`: the ancillary buffer's size
    for recvmsg; `batch`: the most datagrams one sendmany() sends (0: no sendmany). The socket object stays
    its owner's (closed by it); this keeps only its descriptor."""

    def __init__(self, sock: socket.socket, size: int, control: int = 0, batch: int = 0):
        if _CALLS is None:
            raise RuntimeError("held socket calls are not available here")
        self._recv, self._send, self._recvmsg = _CALLS[:3]
        self._sendmmsg = _CALLS[4]
        self.fd = sock.fileno()
        self._fd = ctypes.c_int(self.fd)
        self._flags = ctypes.c_int(_DONTWAIT)
        self.size = int(size)
        self._size = ctypes.c_size_t(self.size)
        self._buf = ctypes.create_string_buffer(self.size)
        self._ctl = ctypes.create_string_buffer(max(1, int(control)))
        self._control = int(control)
        self._iov = _Iovec(ctypes.cast(self._buf, ctypes.c_void_p), self.size)
        self._msg = _Msghdr(None, 0, ctypes.pointer(self._iov), 1,
                            ctypes.cast(self._ctl, ctypes.c_void_p) if control else None, self._control, 0)
        self._msg_ref = ctypes.byref(self._msg)
        self.batch = int(batch) if self._sendmmsg is not None else 0
        if self.batch:
            self._out = ctypes.create_string_buffer(self.batch * self.size)  # the records, end to end
            self._out_iov = (_Iovec * self.batch)()
            self._mmsg = (_Mmsghdr * self.batch)()
            for k in range(self.batch):
                self._mmsg[k].msg_hdr.msg_iov = ctypes.pointer(self._out_iov[k])
                self._mmsg[k].msg_hdr.msg_iovlen = 1
            self._stride = 0  # the record size the iovecs are laid out for
            self._mm_size = ctypes.sizeof(_Mmsghdr)
            self._out_view = memoryview(self._out).cast("B")  # a copy into it keeps the lock (ctypes.memmove drops it)
            self._mmsg_ref = ctypes.byref(self._mmsg)

    def recv(self) -> bytes | None:
        n = self._recv(self._fd, self._buf, self._size, self._flags)
        if n >= 0:
            return self._buf[:n]
        return _again_or_raise()

    def send(self, data: bytes) -> int:
        """The bytes sent (a datagram or CAN frame goes whole or not at all)."""
        n = self._send(self._fd, data, ctypes.c_size_t(len(data)), self._flags)
        if n < 0:
            _send_failed()
        return n

    def sendmany(self, data: bytes, size: int, count: int, start: int = 0) -> int:
        """sendmmsg(2) of records start..count-1 of `data` (`count` records of `size` bytes end to end, count at
        most `batch`, size at most the socket's `size`), copied once into the preallocated buffer when start is 0:
        how many of them went out (the first ones; a datagram or CAN frame goes whole or not at all). None went
        out: BlockingIOError (a full buffer) or OSError, as send() raises them."""
        if start == 0:
            if size != self._stride:  # the iovecs point at the records (once per record size)
                base = ctypes.addressof(self._out)
                for k in range(self.batch):
                    self._out_iov[k].iov_base = base + k * size
                    self._out_iov[k].iov_len = size
                self._stride = size
            self._out_view[:size * count] = data
        ref = self._mmsg_ref if start == 0 else ctypes.byref(self._mmsg, start * self._mm_size)
        n = self._sendmmsg(self._fd, ref, count - start, self._flags)
        if n < 0:
            _send_failed()
        return n

    def recvmsg(self):
        msg = self._msg
        msg.msg_controllen = self._control
        msg.msg_flags = 0
        n = self._recvmsg(self._fd, self._msg_ref, self._flags)
        if n < 0:
            return _again_or_raise()
        return self._buf[:n], self._ancillary(msg.msg_controllen), msg.msg_flags

    def _ancillary(self, length: int) -> list:
        """The control messages received, as socket.recvmsg lists them: [(level, type, data), ...]."""
        return _cmsgs(self._ctl.raw, length)


def _layout(fields, size: int) -> str:
    """A struct format (native byte order, standard sizes) that reads `fields` ([(offset, ctypes type)]) of a
    record of `size` bytes and skips the rest."""
    codes = {ctypes.sizeof(ctypes.c_uint32): "I", ctypes.sizeof(ctypes.c_uint64): "Q"}
    out, at = [], 0
    for off, kind in sorted(fields, key=lambda f: f[0]):
        n = ctypes.sizeof(kind)
        code = codes[n]
        if kind in (ctypes.c_int, ctypes.c_int32, ctypes.c_long, ctypes.c_int64):  # signed
            code = code.lower()
        out.append(f"{off - at}x{code}" if off > at else code)
        at = off + n
    if size > at:
        out.append(f"{size - at}x")
    return "".join(out)


class HeldBatch:
    """`sock`'s waiting datagrams, up to `count`, in one non-blocking recvmmsg(2) with the interpreter lock held.
    `size`: the largest datagram read (a longer one is cut, as HeldSocket.recvmsg cuts it); `control`: each
    datagram's ancillary buffer. The socket stays its owner's; this keeps only its descriptor."""

    def __init__(self, sock: socket.socket, size: int, control: int = 0, count: int = BATCH):
        if not batch_available():
            raise RuntimeError("held recvmmsg is not available here")
        if count < 1:
            raise ValueError(f"HeldBatch count must be at least 1, not {count}")
        self._call = _CALLS[3]
        self.fd = sock.fileno()
        self._fd = ctypes.c_int(self.fd)
        self._flags = ctypes.c_int(_DONTWAIT)
        self.size, self.control, self.count = int(size), int(control), int(count)
        self._vlen = ctypes.c_uint(self.count)
        k, hs = self.count, ctypes.sizeof(_Mmsghdr)
        # the storage: bytearrays (one buffer copy or unpack reads or writes them) seen by ctypes for the pointers
        self._hdr = bytearray(k * hs)
        self._data = bytearray(k * self.size)
        self._ctl = bytearray(max(1, k * self.control))
        self._msgs = (_Mmsghdr * k).from_buffer(self._hdr)
        self._iov = (_Iovec * k)()
        self._buf = (ctypes.c_char * len(self._data)).from_buffer(self._data)  # slices are bytes
        ctl = (ctypes.c_char * len(self._ctl)).from_buffer(self._ctl)
        self._ctl_view = ctl
        base, cbase = ctypes.addressof(self._buf), ctypes.addressof(ctl)
        for i in range(k):
            self._iov[i].iov_base, self._iov[i].iov_len = base + i * self.size, self.size
            h = self._msgs[i].msg_hdr
            h.msg_iov, h.msg_iovlen = ctypes.pointer(self._iov[i]), 1
            h.msg_control = cbase + i * self.control if self.control else None
            h.msg_controllen = self.control
        self._pristine = bytes(self._hdr)
        self._data_at = tuple(range(0, k * self.size, self.size))  # each datagram's place in the data area
        self._ctl_at = tuple(range(0, k * self.control, self.control)) if self.control else ()
        # per number of datagrams received: one unpack of (msg_controllen, msg_flags, msg_len) of each header,
        # one of (cmsg_len, cmsg_level, cmsg_type) of each control area's first message
        hdr = _layout([(_Msghdr.msg_controllen.offset, ctypes.c_size_t), (_Msghdr.msg_flags.offset, ctypes.c_int),
                       (_Mmsghdr.msg_len.offset, ctypes.c_uint)], hs)
        self._unpack_hdr = [None] + [struct.Struct("=" + hdr * n).unpack_from for n in range(1, k + 1)]
        if self.control >= _CMSG_HDR:
            cm = _layout([(_Cmsghdr.cmsg_len.offset, ctypes.c_size_t), (_Cmsghdr.cmsg_level.offset, ctypes.c_int),
                          (_Cmsghdr.cmsg_type.offset, ctypes.c_int)], self.control)
            self._unpack_ctl = [None] + [struct.Struct("=" + cm * n).unpack_from for n in range(1, k + 1)]
        else:
            self._unpack_ctl = None
        if self.control >= _STAMP_LEN:  # the first control message's header and a timespec after it
            cm = _layout([(_Cmsghdr.cmsg_len.offset, ctypes.c_size_t), (_Cmsghdr.cmsg_level.offset, ctypes.c_int),
                          (_Cmsghdr.cmsg_type.offset, ctypes.c_int), (_CMSG_HDR, ctypes.c_long),
                          (_CMSG_HDR + ctypes.sizeof(ctypes.c_long), ctypes.c_long)], self.control)
            self._unpack_stamp = [None] + [struct.Struct("=" + cm * n).unpack_from for n in range(1, k + 1)]
        else:
            self._unpack_stamp = None

    def _receive(self) -> int:
        """One recvmmsg into the buffers: the datagrams received (0: none waits); another error raises OSError."""
        self._hdr[:] = self._pristine  # each msg_controllen as made (the kernel wrote the ones it used)
        n = self._call(self._fd, self._msgs, self._vlen, self._flags, None)
        if n < 0:
            _again_or_raise()  # EAGAIN: nothing waits; anything else raises
            return 0
        return n

    def recvmmsg(self) -> list:
        """The datagrams waiting (at most `count`) as [(data, ancillary, msg_flags)], HeldSocket.recvmsg's triple
        each; [] when none waits; an error raises OSError as recvmsg raises it (one after some datagrams were
        received is the next call's: the kernel keeps it)."""
        n = self._receive()
        if not n:
            return []
        h = self._unpack_hdr[n](self._hdr)
        buf, out = self._buf, []
        add = out.append
        data_at = self._data_at[:n]
        if self._unpack_ctl is None:  # no control buffer: no ancillary data
            for fl, mlen, d in zip(h[1::3], h[2::3], data_at):
                add((buf[d:d + mlen], [], fl))
            return out
        c = self._unpack_ctl[n](self._ctl)
        ctl, hdr, a1, am = self._ctl_view, _CMSG_HDR, _CMSG_ALIGN - 1, -_CMSG_ALIGN
        for length, fl, mlen, cl, lv, ty, d, o in zip(h[0::3], h[1::3], h[2::3], c[0::3], c[1::3], c[2::3], data_at,
                                                      self._ctl_at):
            if hdr <= cl <= length < ((cl + a1) & am) + hdr:  # one whole control message: the usual case
                add((buf[d:d + mlen], [(lv, ty, ctl[o + hdr:o + cl])], fl))
            else:
                add((buf[d:d + mlen], _cmsgs(ctl[o:o + length], length), fl))
        return out

    def recvmmsg_stamped(self) -> list:
        """recvmmsg's records, but one whose control data is one SO_TIMESTAMPNS message alone with its
        nanoseconds below 1e9 has the stamp (sec + nsec * 1e-9, float seconds) in place of its ancillary list:
        the same float a parse of the list gives. Any other keeps its list (the caller parses it as recvmsg's).
        Needs a control buffer of at least CMSG_LEN(sizeof(struct timespec))."""
        if self._unpack_stamp is None:
            raise ValueError(f"HeldBatch control {self.control} is too small for a stamp: at least {_STAMP_LEN}")
        n = self._receive()
        if not n:
            return []
        h = self._unpack_hdr[n](self._hdr)
        c = self._unpack_stamp[n](self._ctl)
        buf, out = self._buf, []
        add = out.append
        ctl, want, sol, kind = self._ctl_view, _STAMP_LEN, _SOL_SOCKET, SO_TIMESTAMPNS
        lim = ((want + _CMSG_ALIGN - 1) & -_CMSG_ALIGN) + _CMSG_HDR  # no second control message fits
        for length, fl, mlen, cl, lv, ty, sec, nsec, d, o in zip(h[0::3], h[1::3], h[2::3], c[0::5], c[1::5], c[2::5],
                                                                 c[3::5], c[4::5], self._data_at, self._ctl_at):
            if cl == want <= length < lim and ty == kind and lv == sol and nsec < 1_000_000_000:
                add((buf[d:d + mlen], sec + nsec * 1e-9, fl))
            else:
                add((buf[d:d + mlen], _cmsgs(ctl[o:o + length], length), fl))
        return out


_CMSG = struct.Struct("=" + _layout([(_Cmsghdr.cmsg_len.offset, ctypes.c_size_t),
                                      (_Cmsghdr.cmsg_level.offset, ctypes.c_int),
                                      (_Cmsghdr.cmsg_type.offset, ctypes.c_int)], _CMSG_HDR))


def _cmsgs(raw: bytes, length: int) -> list:
    """The control messages in `raw` (`length` bytes used), as HeldSocket.recvmsg lists them."""
    out = []
    off = 0
    while off + _CMSG_HDR <= length:
        cl, level, kind = _CMSG.unpack_from(raw, off)
        if cl < _CMSG_HDR:
            break
        out.append((level, kind, raw[off + _CMSG_HDR:off + min(cl, length - off)]))
        off += (cl + _CMSG_ALIGN - 1) & ~(_CMSG_ALIGN - 1)
    return out


def _send_failed():
    """A failed send's errno raised as socket.send raises it: BlockingIOError for a full buffer, else OSError."""
    e = ctypes.get_errno()
    if e in _AGAIN:
        raise BlockingIOError(e, os.strerror(e))
    raise OSError(e, os.strerror(e))


def _again_or_raise():
    e = ctypes.get_errno()
    if e in _AGAIN:
        return None
    raise OSError(e, os.strerror(e))


def nonblocking(sock: socket.socket, size: int):
    """(recv, send) for `sock`: recv() -> the next datagram (at most `size` bytes) or None when none waits,
    send(data) raising BlockingIOError on a full buffer and OSError on a failed send; the held calls where
    they are available, else Python's socket calls with MSG_DONTWAIT (which release the lock)."""
    if _CALLS is not None:
        h = HeldSocket(sock, size)
        return h.recv, h.send
    py_recv, py_send = sock.recv, sock.send

    def recv():
        try:
            return py_recv(size, _DONTWAIT)
        except BlockingIOError:
            return None

    def send(data):
        return py_send(data, _DONTWAIT)

    return recv, send
