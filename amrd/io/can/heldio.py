"""Non-blocking socket calls that keep the interpreter lock: the tick's CAN I/O without a lock hand-over.

Why: every call of Python's `socket.recv` / `send` / `recvmsg` releases the interpreter lock around the
system call, even with MSG_DONTWAIT, where the call cannot block. A thread waiting for the lock (a zenoh
callback with a pose, the telemetry thread, any thread of a HIL or a monitor in the process) takes it at
that moment, and the control thread, back from a call of a few microseconds, waits for it: at least until
the switch interval (realtime.switch_interval_s) makes the other thread drop it, and for as long as the
other thread is descheduled while it holds it (another CPU's load: milliseconds). A tick makes one call per
frame received and per frame sent (30-40 a tick on two buses), so the read and write phases, not the
supervise phase that makes none, carried most of the long ticks (docs/performance.md §The tick's system
calls and the interpreter lock).

How: the same libc calls through `ctypes.PyDLL`, whose foreign calls keep the lock held. That is right only
for a call that cannot block: every call here passes MSG_DONTWAIT, so the lock is held for the system
call's own microseconds and the tick hands the lock over only where it means to (its sleep).

  HeldSocket(sock, size).recv()      -> bytes | None       one datagram / frame, None when none waits
  HeldSocket(sock, size).send(data) -> int                 raises BlockingIOError / OSError as socket.send
  HeldSocket(sock, size).recvmsg(n)  -> (data, ancillary, msg_flags) | None: socket.recvmsg's first three
                                        (the ancillary data as [(level, type, bytes)]), None when none waits

`available()` says whether the process's C library offers them (Linux's does); where it does not, callers
keep Python's socket calls. AMRD_HELD_IO=0 in the environment turns them off (the A/B of the bench)."""
from __future__ import annotations

import ctypes
import errno
import os
import socket

__all__ = ["HeldSocket", "available"]

_DONTWAIT = int(socket.MSG_DONTWAIT)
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


_CMSG_ALIGN = ctypes.sizeof(ctypes.c_size_t)
_CMSG_HDR = ctypes.sizeof(_Cmsghdr)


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
    return recv, send, recvmsg


_CALLS = _load()


def available() -> bool:
    """Whether the held calls are there (a C library with recv / send / recvmsg, and not AMRD_HELD_IO=0)."""
    return _CALLS is not None


class HeldSocket:
    """`sock`'s non-blocking receive and send with the interpreter lock held. `size`: the largest datagram or
    frame read (a longer one is cut, as socket.recv(size) cuts it); `control`: the ancillary buffer's size
    for recvmsg. The socket object stays its owner's (closed by it); this keeps only its descriptor."""

    def __init__(self, sock: socket.socket, size: int, control: int = 0):
        if _CALLS is None:
            raise RuntimeError("held socket calls are not available here")
        self._recv, self._send, self._recvmsg = _CALLS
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

    def recv(self) -> bytes | None:
        n = self._recv(self._fd, self._buf, self._size, self._flags)
        if n >= 0:
            return self._buf[:n]
        return _again_or_raise()

    def send(self, data: bytes) -> int:
        """The bytes sent (a datagram or CAN frame goes whole or not at all)."""
        n = self._send(self._fd, data, ctypes.c_size_t(len(data)), self._flags)
        if n < 0:
            e = ctypes.get_errno()
            if e in _AGAIN:
                raise BlockingIOError(e, os.strerror(e))
            raise OSError(e, os.strerror(e))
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
        out = []
        raw = self._ctl.raw
        off = 0
        while off + _CMSG_HDR <= length:
            h = _Cmsghdr.from_buffer_copy(raw, off)
            if h.cmsg_len < _CMSG_HDR:
                break
            out.append((h.cmsg_level, h.cmsg_type, raw[off + _CMSG_HDR:off + min(h.cmsg_len, length - off)]))
            off += (h.cmsg_len + _CMSG_ALIGN - 1) & ~(_CMSG_ALIGN - 1)
        return out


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
