"""The Python interpreter the daemon runs on, and what its build costs the tick.

    interpreter.report()          -> {"executable", "version", "libpython", "build", "note"}
    interpreter.summary()         -> "python 3.11.2 static (/usr/bin/python3.11)" (+ the note of a shared build)
    interpreter.libpython(maps)   -> the path of a libpython*.so mapped in /proc/<pid>/maps text, or None
    interpreter.speed_us()        -> a fixed pure-Python workload's best-of time [us] (benchmarks only)

The tick is Python: how fast the interpreter itself runs moves every phase of it. A CPython whose
interpreter runs from a shared libpython (`--enable-shared`: pyenv's and python-build's usual build, -O3,
no PGO or LTO, every internal call through the PLT) ran the robot rows' tick 15-30 % slower on the same host
than a distribution's statically linked, optimised python3 executable (Debian's /usr/bin/python3): docs/performance.md §"The interpreter's build". The build is read from the running
process (a libpython*.so mapped in /proc/self/maps), not from sysconfig: Debian's sysconfig describes the
shared library it ships for embedding, not the executable that runs.
"""
from __future__ import annotations

import os
import platform
import sys
import time

_SHARED_NOTE = ("the interpreter runs from a shared libpython ({lib}): the tick's Python runs 15-30 % slower "
                "than on a statically linked, optimised python3 such as Debian's /usr/bin/python3; make the venv "
                "with that one (docs/service.md)")


def libpython(maps: str) -> str | None:
    """The path of the first libpython*.so mapped in a /proc/<pid>/maps text, or None (a static executable)."""
    for line in maps.splitlines():
        parts = line.split(None, 5)  # address, perms, offset, device, inode, path
        if len(parts) == 6:
            name = os.path.basename(parts[5].strip())
            if name.startswith("libpython") and ".so" in name:
                return parts[5].strip()
    return None


_own: dict | None = None  # this process's report, read once (libpython is mapped at start, before any import)


def report(maps: str | None = None) -> dict:
    """What runs this process (`maps`: a /proc/<pid>/maps text; None: this process's, read once): the
    executable (its real path), the version, the libpython it runs from (None: linked into the executable),
    `build` "static" | "shared" | "unknown" (no /proc), and a one-line `note` ("" unless shared)."""
    global _own
    if maps is None:
        if _own is None:
            try:
                with open("/proc/self/maps") as f:
                    _own = report(f.read())
            except OSError:
                _own = report("")
                _own.update(build="unknown", note="")
        return dict(_own)
    lib = libpython(maps)
    build = "shared" if lib else "static"
    return {"executable": os.path.realpath(sys.executable), "version": platform.python_version(),
            "implementation": platform.python_implementation(), "libpython": lib, "build": build,
            "note": _SHARED_NOTE.format(lib=lib) if lib else ""}


def summary(r: dict | None = None) -> str:
    """One phrase for a log line: "python 3.11.2 static (/usr/bin/python3.11)", and the note of a shared build."""
    r = r if r is not None else report()
    return f"python {r['version']} {r['build']} ({r['executable']})" + (f": {r['note']}" if r["note"] else "")


class _P:
    __slots__ = ("a", "b")

    def __init__(self, a, b):
        self.a = a
        self.b = b


def _work(n: int) -> float:
    """Attribute reads, small objects and dict look-ups: the tick's kind of Python."""
    d = {}
    t = 0.0
    for i in range(n):
        p = _P(i, 1.5)
        d[i & 63] = p
        t += p.a * p.b + d.get(i & 31, p).b
    return t


def speed_us(n: int = 20000, repeats: int = 7) -> float:
    """The best of `repeats` runs of a fixed workload of `n` iterations [us]: the interpreter's own speed on
    this host, for a benchmark's header (a ratio between two interpreters measured in the same minute)."""
    best = float("inf")
    for _ in range(max(1, int(repeats))):
        t0 = time.perf_counter()
        _work(int(n))
        best = min(best, time.perf_counter() - t0)
    return best * 1e6
