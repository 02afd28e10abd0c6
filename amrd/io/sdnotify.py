"""sd_notify(3) without libsystemd: datagrams to $NOTIFY_SOCKET (a path, or '@name' for the
abstract namespace).

    n = SdNotifier.from_env()      # no-op object when NOTIFY_SOCKET is unset
    n.ready("IDLE"); n.status("RUNNING"); n.watchdog(); n.stopping()

`watchdog_interval` is WATCHDOG_USEC in seconds (None when the watchdog is off or WATCHDOG_PID names
another process); the daemon sends WATCHDOG=1 every interval/2 while its loop is healthy. Sending
never blocks and never raises (errors are counted in `errors`).
"""
from __future__ import annotations

import os
import socket


class SdNotifier:
    def __init__(self, address: str | None, watchdog_usec: int | None = None):
        self.address = address
        self.errors = 0
        self.sent: list[str] = []  # last messages (bounded), for diagnostics
        self._sock = None
        self.watchdog_interval = (watchdog_usec / 1e6) if watchdog_usec else None
        if address:
            addr = address
            if addr.startswith("@"):
                addr = "\0" + addr[1:]
            self._addr = addr
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            except OSError:
                self._sock = None
                self.errors += 1

    @classmethod
    def from_env(cls, env=None, unset: bool = False) -> "SdNotifier":
        env = os.environ if env is None else env
        addr = env.get("NOTIFY_SOCKET") or None
        usec = None
        try:
            if env.get("WATCHDOG_USEC"):
                pid = env.get("WATCHDOG_PID")
                if not pid or int(pid) == os.getpid():
                    usec = int(env["WATCHDOG_USEC"])
        except ValueError:
            usec = None
        n = cls(addr, usec)
        if unset and env is os.environ:
            for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
                os.environ.pop(k, None)
        return n

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, text: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto(text.encode("utf-8", "replace"), self._addr)
        except OSError:
            self.errors += 1
            return False
        self.sent.append(text)
        if len(self.sent) > 100:
            del self.sent[:50]
        return True

    def ready(self, status: str = "") -> None:
        self.notify("READY=1\nMAINPID=%d" % os.getpid() + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def status(self, status: str) -> None:
        self.notify(f"STATUS={_one_line(status)}")

    def watchdog(self) -> None:
        self.notify("WATCHDOG=1")

    def stopping(self, status: str = "") -> None:
        self.notify("STOPPING=1" + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(s: str) -> str:
    return " ".join(str(s).split())[:400]
