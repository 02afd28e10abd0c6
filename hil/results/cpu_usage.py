"""CPU time of this process's threads and of another process, from /proc (Linux), over a window.

`Sampler(worker_pid)`: `start()` at the window's beginning, `stop()` at its end -> the share of one core
each group of threads used in between (utime + stime of /proc/self/task/TID/stat, clock ticks of
SC_CLK_TCK: 10 ms at 100 Hz, so a window of 10 s resolves 0.1 % of a core), and the resident memory.

Groups: `daemon` the daemon's own threads (the loop, the telemetry thread, the zenoh link's publisher and
reply threads, zenoh's Python callback threads, zenoh's runtime threads: shared with the rig's own zenoh
session, the same process), `rig` the HIL's threads in this process (its main thread, the canary),
`selection_worker` the selection worker process. Threads are named by Python's thread names where they are
Python threads, by /proc comm otherwise.
"""
from __future__ import annotations

import os
import threading
import time

from hil.procs.child import rss_kb

RIG_THREADS = ("MainThread", "hil-canary")


def _ticks(path: str) -> int:
    try:
        with open(path) as f:
            s = f.read()
    except OSError:
        return 0
    fields = s[s.rindex(")") + 2:].split()
    return int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15 of stat)


def _comm(tid: int) -> str:
    try:
        with open(f"/proc/self/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return "?"


def _threads() -> dict[int, tuple[str, int]]:
    names = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
    out = {}
    try:
        tids = [int(x) for x in os.listdir("/proc/self/task")]
    except OSError:
        return out
    for tid in tids:
        out[tid] = (names.get(tid) or _comm(tid), _ticks(f"/proc/self/task/{tid}/stat"))
    return out


class Sampler:
    def __init__(self, worker_pid: int | None = None):
        self.worker_pid = worker_pid
        self.hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self._t0 = None
        self._th0: dict = {}
        self._w0 = 0

    def start(self) -> None:
        self._t0 = time.monotonic()
        self._th0 = _threads()
        self._w0 = _ticks(f"/proc/{self.worker_pid}/stat") if self.worker_pid else 0

    def stop(self) -> dict:
        dt = time.monotonic() - self._t0
        th1 = _threads()
        per: dict[str, float] = {}
        for tid, (name, t1) in th1.items():
            t0 = self._th0.get(tid, (name, 0))[1]
            per[name] = per.get(name, 0.0) + (t1 - t0)
        pct = {k: 100.0 * v / self.hz / dt for k, v in per.items()}
        rig = sum(v for k, v in pct.items() if k in RIG_THREADS)
        daemon = sum(v for k, v in pct.items() if k not in RIG_THREADS)
        out = {"window_s": dt, "daemon_pct": daemon, "rig_pct": rig,
               "threads_pct": {k: round(v, 2) for k, v in sorted(pct.items(), key=lambda kv: -kv[1]) if v > 0},
               "rss_kb": rss_kb()}
        if self.worker_pid:
            w1 = _ticks(f"/proc/{self.worker_pid}/stat")
            out["selection_worker_pct"] = 100.0 * (w1 - self._w0) / self.hz / dt
            out["selection_worker_rss_kb"] = rss_kb(self.worker_pid)
        return out
