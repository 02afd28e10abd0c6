"""The soak's own bookkeeping: the resident memory of every process of the run every `rss_every_s`, the
operator's count of the telemetry stream, and the operator's recovery replayed after a trip, so that one
guard or fault does not end the soak.

A trip (the daemon out of RUNNING) is recorded (time, state, reason, faults), then reset, trajectory and
start are sent. Lock-step: commands apply at the next tick, so they are sent once and judged at the next
sample; real time: bounded waits until RUNNING. At most MAX_RECOVERIES are recorded; the daemon itself
is unchanged.

The memory samples live in this process, the daemon's: they are kept in arrays allocated (and written, so
resident) before the motion begins (`RssSeries`), so that the soak's own keeping does not show as the
daemon's growth. The processes: `daemon` (this one: the daemon, its zenoh session, the operator's), the
daemon's `selector` worker, and with `--nodes process` the `nodes` and `mocap` children."""
from __future__ import annotations

import sys
import threading
import time

import numpy as np

from amrd import payloads

from hil.procs.child import memory_kb

MAX_RECOVERIES = 1000
SERIES_POINTS = 30  # the RSS samples kept in the JSON: a step at a trip or a steady slope tell apart
WARMUP_S = 120.0  # the growth judged after the warm-up: imports, caches and zenoh's buffers settle in it
SERIES_CAPACITY = 2048  # samples kept per process; past it every other one is dropped (bounded, in place)
DRAIN_S = 1.0  # at the end, how long the telemetry watch waits for documents still on their way


def growth_after_warmup(samples: list, warmup_s: float = WARMUP_S) -> dict:
    """{from_s, to_s, kb, slope_kb_per_min, warm}: growth of the (t, kB) samples from the first one at
    t >= warmup_s to the last, and the least-squares slope over those samples (a leak is a steady slope, an
    arena or a cache one step). `warm` False: the run ended before the warm-up, the whole series is given
    and nothing should be judged on it."""
    if not samples:
        return {"from_s": None, "to_s": None, "kb": 0, "slope_kb_per_min": 0.0, "warm": False}
    after = [s for s in samples if s[0] >= warmup_s]
    warm = len(after) >= 2
    after = after if warm else samples
    t = np.array([float(x[0]) for x in after])
    v = np.array([float(x[1]) for x in after])
    slope = float(np.polyfit(t, v, 1)[0]) * 60.0 if len(after) >= 2 and np.ptp(t) > 0 else 0.0
    return {"from_s": round(float(t[0]), 1), "to_s": round(float(t[-1]), 1), "kb": int(v[-1] - v[0]),
            "slope_kb_per_min": round(slope, 1), "warm": warm}


def rss_summary(series: "RssSeries", warmup_s: float = WARMUP_S) -> dict:
    """One process's figures over the samples of its last pid (a restarted process, the selection worker,
    is judged from its restart): VmRSS start, end, growth, samples, `after_warmup` (growth_after_warmup of
    VmRSS), `anon_after_warmup` and `file_after_warmup` (its anonymous and file-backed parts), restarts and
    the thinned series [[t_s, VmRSS kB], ...] and `anon_series`."""
    rows = series.rows()
    if not len(rows):
        return {"samples": 0}
    pids = [int(p) for p in rows[:, 4]]
    last = pids[-1]
    mine = rows[rows[:, 4] == last]
    restarts = sum(1 for a, b in zip(pids, pids[1:]) if a != b)

    def col(r, i):
        return [(float(x[0]), int(x[i])) for x in r]

    return {"start": int(rows[0, 1]), "end": int(rows[-1, 1]), "growth": int(rows[-1, 1] - rows[0, 1]),
            "samples": len(rows), "after_warmup": growth_after_warmup(col(mine, 1), warmup_s),
            "anon_after_warmup": growth_after_warmup(col(mine, 2), warmup_s),
            "file_after_warmup": growth_after_warmup(col(mine, 3), warmup_s), "restarts": restarts,
            "series": thin(col(rows, 1)), "anon_series": thin(col(rows, 2))}


class RssSeries:
    """(t [s], VmRSS, RssAnon, RssFile [kB], pid) samples of one process in a preallocated array of
    `capacity` rows. When full, every other row is dropped in place and from then on one sample in two is
    kept (the spacing doubles); the latest sample is always kept aside, so the series ends at the last one.
    A 60-minute soak at 5 s (720 samples) is kept whole; nothing is allocated after the start."""

    COLS = 5

    def __init__(self, capacity: int = SERIES_CAPACITY):
        self._a = np.full((max(4, int(capacity)), self.COLS), -1.0)  # written: resident from the start
        self._last = np.full(self.COLS, -1.0)
        self._n = 0
        self._seen = 0
        self._stride = 1

    def add(self, t: float, mem: dict | int, pid: int = 0) -> None:
        """`mem`: hil.procs.child.memory_kb's {rss, anon, file} (an int: VmRSS alone, anon = rss, file 0)."""
        if not isinstance(mem, dict):
            mem = {"rss": int(mem), "anon": int(mem), "file": 0}
        self._last[:] = (t, mem["rss"], mem["anon"], mem["file"], pid)
        self._seen += 1
        if (self._seen - 1) % self._stride:
            return
        a = self._a
        if self._n == a.shape[0]:
            half = (self._n + 1) // 2
            a[:half] = a[: self._n : 2]  # rows 0, 2, 4, ...: in place, front to back
            self._n = half
            self._stride *= 2
        a[self._n] = self._last
        self._n += 1

    def _tail(self) -> bool:
        return bool(self._seen) and self._a[self._n - 1, 0] != self._last[0]

    def __len__(self) -> int:
        return self._n + (1 if self._tail() else 0)

    def rows(self) -> np.ndarray:
        r = self._a[: self._n]
        return np.vstack([r, self._last]) if self._tail() else r

    def samples(self) -> list[tuple[float, int]]:
        """(t, VmRSS kB) rows."""
        return [(float(x[0]), int(x[1])) for x in self.rows()]

    def pids(self) -> list[int]:
        return [int(x[4]) for x in self.rows()]


class TelemetryWatch:
    """The operator's view of the telemetry stream (`amr/R/state`) during a real-time soak: every
    document's `seq` is checked against the previous one; `lost` counts the seq numbers never received
    between the first and the last one seen, `reordered` the documents older than one already seen."""

    def __init__(self, session, robot: str):
        self._lock = threading.Lock()
        self.received = self.lost = self.reordered = self.bad = 0
        self.first = self.last = None
        self._sub = session.declare_subscriber(payloads.keys(robot)["state"], self._on_state)

    def _on_state(self, sample) -> None:
        try:
            seq = int(payloads.loads(sample.payload.to_bytes(), "state")["seq"])
        except Exception:
            with self._lock:
                self.bad += 1
            return
        with self._lock:
            self.received += 1
            if self.last is None:
                self.first = self.last = seq
            elif seq > self.last:
                self.lost += seq - self.last - 1
                self.last = seq
            else:
                self.reordered += 1

    def drain(self, timeout_s: float = DRAIN_S) -> None:
        """Wait (bounded) until no document has arrived for 0.2 s: the last ones published are counted."""
        end = time.monotonic() + timeout_s
        n = -1
        while time.monotonic() < end:
            with self._lock:
                if self.received == n:
                    return
                n = self.received
            time.sleep(0.2)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass

    def summary(self, published: int | None = None) -> dict:
        """The counts; `published`: the seq of the daemon's last document (its publisher numbers every
        document it builds and hands to the link, `amrd.runtime.publisher`). `lost` then also counts the
        tail never received: published - last_seq; the documents before the first one received (`before_first`:
        published before the subscription reached the daemon) are reported, not counted."""
        with self._lock:
            out = {"received": self.received, "lost": self.lost, "reordered": self.reordered,
                   "unparsed": self.bad, "first_seq": self.first, "last_seq": self.last}
        if published is not None:
            out["published"] = int(published)
            last = out["last_seq"] or 0
            out["lost"] += max(0, int(published) - last)
            out["before_first"] = max(0, (out["first_seq"] or (int(published) + 1)) - 1)
        return out


def thin(samples: list, points: int = SERIES_POINTS) -> list:
    """[[t_s, kB], ...]: at most `points` of the (t, kB) samples, evenly spaced, the first and last kept."""
    if not samples:
        return []
    k = max(1, -(-len(samples) // points))
    picked = samples[::k]
    if picked[-1] is not samples[-1]:
        picked = picked + [samples[-1]]
    return [[round(float(t), 1), int(v)] for t, v in picked]


class Soak:
    def __init__(self, rig, trajectory: dict, lockstep: bool, rss_every_s: float, warmup_s: float = WARMUP_S,
                 memtrace=None):
        self.rig, self.trajectory, self.lockstep, self.rss_every_s = rig, trajectory, lockstep, rss_every_s
        self.warmup_s = float(warmup_s)
        self.rss = {k: RssSeries() for k in self._pids()}  # process -> its samples (wall s since the start, kB)
        self._rss_t = None
        self.recoveries: list[dict] = []
        self.telemetry = None if lockstep else TelemetryWatch(rig.session, rig.build.zenoh.robot)
        self.memtrace = memtrace  # hil.results.memtrace.MemoryTrace or None: its baseline at the warm-up's end

    def _pids(self) -> dict:
        """The run's processes: this one (the daemon's), the daemon's selection worker, the HIL children."""
        import os

        out = {"daemon": os.getpid()}
        sel = getattr(self.rig.daemon, "selector", None)
        wp = getattr(sel, "worker_pid", None)
        if wp:
            out["selector"] = int(wp)
        for k in ("nodes", "mocap"):
            ch = getattr(self.rig, f"{k}_proc", None)
            if ch is not None:
                out[k] = int(ch.pid)
        return out

    def sample(self, t_wall: float, tau: float) -> None:
        """After a tick (lock-step) or a poll (real time): t_wall wall seconds and tau motion seconds in."""
        if self._rss_t is None or t_wall - self._rss_t >= self.rss_every_s:
            self._rss_t = t_wall
            for k, pid in self._pids().items():
                if k in self.rss:
                    self.rss[k].add(t_wall, memory_kb(pid), pid)
            if self.memtrace is not None and t_wall >= self.warmup_s:
                self.memtrace.mark()
        if self.lockstep:
            self._recover_lockstep(tau)
        else:
            self._recover_realtime(t_wall)

    def rss_figures(self) -> dict:
        """{process: rss_summary} of every process sampled."""
        return {k: rss_summary(v, self.warmup_s) for k, v in self.rss.items() if len(v)}

    def _trip(self, t: float) -> dict:
        d = self.rig.daemon
        return {"t_s": round(t, 3), "state": d.state, "reason": sys.intern(str(d.fault_reason or d.stop_reason or "")),
                "faults": tuple(sys.intern(str(f)) for f in d.faults)}

    def _recover_lockstep(self, tau: float) -> None:
        d, rec = self.rig.daemon, self.recoveries
        if rec and rec[-1].get("recovered") is None:
            rec[-1]["recovered"] = d.state == "RUNNING"
        if d.state == "RUNNING" or len(rec) >= MAX_RECOVERIES:
            return
        rec.append({**self._trip(tau), "recovered": None})
        for verb, body in (("reset", b""), ("trajectory", self.trajectory), ("start", b"")):
            self.rig.command(verb, body)

    def _recover_realtime(self, t_wall: float) -> None:
        d, cmd = self.rig.daemon, self.rig.command
        if d.state == "RUNNING" or len(self.recoveries) >= MAX_RECOVERIES:
            return
        entry = self._trip(t_wall)
        time.sleep(0.2)
        replies = [cmd("reset"), cmd("trajectory", self.trajectory), cmd("start")]
        deadline = time.monotonic() + 2.0
        while d.state != "RUNNING" and time.monotonic() < deadline:
            time.sleep(0.05)
            if d.state == "IDLE":
                replies.append(cmd("start"))
        entry["recovered"] = d.state == "RUNNING"
        if not entry["recovered"]:
            entry["replies"] = distinct(replies)
        self.recoveries.append(entry)


def distinct(replies: list) -> list[dict]:
    """The replies of one recovery as one line each ('ok: IDLE', 'error: start refused: faults: ...'), each
    distinct one once with how many times it came, in the order they first came: a start refused forty times
    in the bounded wait is one entry, not forty, and the same line of many recoveries one string (interned):
    the recoveries are kept in the daemon's process for the whole soak."""
    out: dict = {}
    for r in replies:
        if isinstance(r, dict) and r.get("ok"):
            res = r.get("result")
            k = "ok: " + str(res.get("state", "")) if isinstance(res, dict) else "ok"
        else:
            k = "error: " + str(r.get("error", r) if isinstance(r, dict) else r)
        k = sys.intern(k)
        if k in out:
            out[k]["times"] += 1
        else:
            out[k] = {"reply": k, "times": 1}
    return list(out.values())
