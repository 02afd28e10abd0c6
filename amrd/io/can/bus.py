"""Facts about an open python-can bus and what it raised: whether it may return this socket's own frames,
and an exception as one line (the link's events and setup errors quote backends' messages through it)."""
from __future__ import annotations

import socket

_SOL_CAN_RAW, _CAN_RAW_RECV_OWN_MSGS = 101, 4  # linux/can/raw.h


def one_line(e: BaseException, limit: int = 200) -> str:
    s = " ".join(str(e).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def bus_may_echo(bus) -> bool:
    """Whether `bus` may return this socket's own sent frames (unknown: True)."""
    own = getattr(bus, "receive_own_messages", None)
    if isinstance(own, bool):
        return own
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        try:
            return bool(sock.getsockopt(_SOL_CAN_RAW, _CAN_RAW_RECV_OWN_MSGS))
        except OSError:
            return True
    return True

