"""The PM QoS CPU latency request (build key `realtime.cpu_dma_latency_us`): while the daemon's loop runs it
holds /dev/cpu_dma_latency open with that value written (a 32-bit int, microseconds), which asks the kernel
to keep every CPU out of idle states whose exit latency is larger; the kernel drops the request when the file
is closed (`release`, or the process ending). 0 keeps the CPUs polling in their idle loop (no halt at all);
a few tens of µs keeps them out of the deep C-states (whose exit costs 100 µs or more and, on most
processors, flushes the core's own caches) while leaving the shallow ones. cyclictest makes the same request
(value 0) by default for as long as it runs.

Never fatal: a request the daemon may not make (the device is root's, 0600, by default: a udev rule or the
unit's DeviceAllow/group gives it to the daemon's user) is a report with `applied` false, which the daemon
turns into one journal line, and the loop runs without it.

    req = CpuLatencyRequest(us)          # us None: not requested
    report = req.acquire()               # {"knob", "requested", "applied", "detail"}, as realtime.apply's
    ...
    req.release()                        # idempotent
"""
from __future__ import annotations

import os
import struct

DEVICE = "/dev/cpu_dma_latency"
KNOB = "cpu_dma_latency_us"


class CpuLatencyRequest:
    def __init__(self, us: int | None, path: str | None = None):
        self.us = None if us is None else int(us)
        self._path = path  # None: DEVICE
        self.fd: int | None = None

    @property
    def path(self) -> str:
        return self._path or DEVICE

    @property
    def held(self) -> bool:
        return self.fd is not None

    def acquire(self) -> dict:
        """Open the device and write the value; the request holds until `release`. Never raises."""
        r = {"knob": KNOB, "requested": self.us, "applied": False, "detail": ""}
        if self.us is None:
            r["detail"] = "not requested"
            return r
        if self.fd is not None:
            r.update(applied=True, detail=f"PM QoS CPU latency {self.us} us held ({self.path})")
            return r
        try:
            fd = os.open(self.path, os.O_RDWR | getattr(os, "O_CLOEXEC", 0))
        except PermissionError:
            r["detail"] = (f"not permitted to open {self.path} (root's by default: a udev rule or the unit's "
                           f"group gives it to the daemon's user)")
            return r
        except FileNotFoundError:
            r["detail"] = f"{self.path} does not exist (a kernel without PM QoS)"
            return r
        except OSError as e:
            r["detail"] = f"opening {self.path} failed: {e.strerror or e}"
            return r
        try:
            os.write(fd, struct.pack("i", self.us))
        except OSError as e:
            os.close(fd)
            r["detail"] = f"writing {self.path} failed: {e.strerror or e}"
            return r
        self.fd = fd
        r.update(applied=True, detail=f"PM QoS CPU latency {self.us} us held ({self.path}"
                                      f"{_effective(fd)})")
        return r

    def release(self) -> None:
        fd, self.fd = self.fd, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


def _effective(fd: int) -> str:
    """The device reads the CPUs' current limit (the smallest request of all processes): ', reads N us'."""
    try:
        b = os.pread(fd, 4, 0)
    except OSError:
        return ""
    return f", reads {struct.unpack('i', b)[0]} us" if len(b) == 4 else ""
