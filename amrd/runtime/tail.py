"""The periods the loop misses, and the longest ticks: what was long each time.

A period is missed when a tick ends after the next deadline (an overrun), and so is every deadline the loop
then skips (amrd.runtime.loop). The loop hands every tick to `MissTail.after`; for each overrun the record
keeps one entry (the first `limit`; the counts are complete):

  t_s       when, since the record began [s]; `at` the deadline on the loop's clock
  late_us   the wake-up's lateness (wake - deadline): the OS, or another thread holding the interpreter lock
            when the deadline came
  tick_us   the tick's wall time; over_us how far past the next deadline it ended
  missed    1 + the deadlines skipped after it
  cause     'late wake-up' when the lateness was the larger share of the period, else 'long tick'
  phase     the tick's longest phase (read / supervise / write / publish) and `split` every phase's
            [wall, cpu] [us]: cpu < wall is time the loop thread waited (the lock, a page fault, the host)
  state     the daemon's state then (a stopped robot's ticks are not the running loop's)
  tags      what the tick did (`note`: switch, selection_taken, plan, telemetry, command, event kinds, ...)
  gc        the interpreter's collections overlapping [deadline - period, end], [ms, generation, thread]
  threads   the process's other threads since the previous sample (every `cpu_every_s` and at each miss),
            over `window_ms`: the three busiest [name, ms on a CPU, ms waiting for one] (ThreadSched: a
            thread that held the lock ran, or waited for a CPU while holding it); `loop_sched_ms` the loop
            thread's own [on a CPU, waiting for one] (a SCHED_FIFO loop that waits for a CPU was preempted)

Beside them the `worst` ticks by duration (split, tags, gc; no thread sample), missed or not. Costs on the
loop thread: a compare per tick, a thread sample (one clock read per thread) every `cpu_every_s`, an entry
only at a miss or a new worst tick; the collections' probe is a gc callback (two clock reads a collection),
installed while the daemon's loop runs (`start` / `stop`).

`report()` is the record as a document (daemon stats `missed`, the HIL's real-time JSON); `with_host` adds
what cyclictest, run at the same time, saw at each late wake-up (a host stall is named, not hidden);
`summary(report, periods)` the one line the bench prints. Everything but `after` and `note` is for other
threads or the end of the run.
"""
from __future__ import annotations

import bisect
import collections
import gc
import os
import threading
import time

import numpy as np

WAKE, TICK = "late wake-up", "long tick"
CAUSES = (WAKE, TICK)
PHASES = ("read", "supervise", "write", "publish")
HOST = "host stall (cyclictest)"  # a late wake-up cyclictest saw too
OWN = "in the process"  # a late wake-up cyclictest did not see


def _counts(raw: bytes | None) -> tuple[int, int] | None:
    """A schedstat line's first two fields (ns on a CPU, ns waiting for one), or None."""
    try:
        f = raw.split()
        return int(f[0]), int(f[1])
    except (AttributeError, ValueError, IndexError):
        return None


class ThreadSched:
    """Every thread of this process, as the scheduler counts it (/proc/self/task/TID/schedstat: ns on a CPU,
    ns runnable but waiting for one, read through a descriptor kept open: one read a thread). A thread that
    waits for a CPU while it holds the interpreter lock holds up every other thread that wants the lock."""

    def __init__(self, refresh_s: float = 1.0):
        self.refresh_s = float(refresh_s)
        self._fds: dict[int, int] = {}
        self._names: dict[int, str] = {}
        self._t_list = -float("inf")
        self.last: dict[int, tuple[int, int]] = {}
        self.t_last = None

    def _refresh(self, t: float) -> None:
        self._t_list = t
        try:
            tids = {int(x) for x in os.listdir("/proc/self/task")}
        except OSError:
            return
        for tid in [x for x in self._fds if x not in tids]:
            os.close(self._fds.pop(tid))
        py = {th.native_id: th.name for th in threading.enumerate()}
        for tid in tids:
            if tid not in self._fds:
                try:
                    self._fds[tid] = os.open(f"/proc/self/task/{tid}/schedstat", os.O_RDONLY)
                except OSError:
                    continue
            if tid in py:
                self._names[tid] = py[tid]
            elif tid not in self._names:
                try:
                    with open(f"/proc/self/task/{tid}/comm") as f:
                        self._names[tid] = f.read().strip()
                except OSError:
                    self._names[tid] = str(tid)

    def sample(self, t: float, delta: bool = True) -> dict[int, tuple[int, int]] | None:
        """Read every thread's counters (one pread a thread, kept as read); with `delta`, return each thread's
        (on-CPU ns, waiting-for-a-CPU ns) increase since the previous sample (None the first time). The
        periodic baseline takes delta=False: the text is parsed only at a miss, where the increase is wanted
        (the loop's sample every 50 ms, 26 threads: 114 -> 58 us warm, ~205-230 -> 160-175 us cold; the reads
        themselves are most of it cold)."""
        if t - self._t_list >= self.refresh_s:
            self._refresh(t)
        pread = os.pread
        now = {}
        for tid, fd in self._fds.items():
            try:
                now[tid] = pread(fd, 96, 0)
            except OSError:  # the thread has ended
                pass
        prev, self.last = self.last, now
        t_prev, self.t_last = self.t_last, t
        if not delta or t_prev is None or not prev:
            return None
        out = {}
        for tid, raw in now.items():
            a, b = _counts(raw), _counts(prev.get(tid)) or (0, 0)
            if a is not None:
                out[tid] = (a[0] - b[0], a[1] - b[1])
        return out

    def name(self, tid: int) -> str:
        return self._names.get(tid, str(tid))

    def close(self) -> None:
        for fd in self._fds.values():
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds.clear()
        self.last, self.t_last = {}, None


class GcProbe:
    """The interpreter's collections (gc.callbacks): per generation the count and time, and the ones longer
    than `min_s` with their time on time.monotonic and thread (the last `keep`)."""

    def __init__(self, min_s: float = 20e-6, keep: int = 256):
        self.min_s = float(min_s)
        self.long: collections.deque = collections.deque(maxlen=int(keep))
        self.count = [0, 0, 0]
        self.total_s = [0.0, 0.0, 0.0]
        self._t0 = None
        self._on = False

    def _cb(self, phase, info) -> None:
        if phase == "start":
            self._t0 = time.monotonic()
            return
        t0 = self._t0
        if t0 is None:
            return
        dt = time.monotonic() - t0
        g = int(info.get("generation", 0))
        if 0 <= g < 3:
            self.count[g] += 1
            self.total_s[g] += dt
        if dt >= self.min_s:
            self.long.append((t0, dt, g, threading.get_ident()))

    def start(self) -> None:
        if not self._on:
            gc.callbacks.append(self._cb)
            self._on = True

    def stop(self) -> None:
        if self._on:
            try:
                gc.callbacks.remove(self._cb)
            except ValueError:
                pass
            self._on = False

    def within(self, t0: float, t1: float) -> list:
        """The long collections overlapping [t0, t1]: (start, duration, generation, thread ident)."""
        return [c for c in list(self.long) if c[0] <= t1 and c[0] + c[1] >= t0]

    def report(self) -> dict:
        return {"count": list(self.count), "ms": [round(s * 1e3, 1) for s in self.total_s],
                "longest_ms": round(max((c[1] for c in self.long), default=0.0) * 1e3, 2)}


class MissTail:
    """The record of the loop's missed periods and worst ticks (module doc). `period` [s]; `split` the
    daemon's TickSplit (its last row is the tick just ended); `tags` the list the tick notes into (cleared by
    the tick's owner at its start); `virtual`: a stepped clock (no thread or gc times, which are wall time)."""

    def __init__(self, period: float, split=None, tags: list | None = None, limit: int = 200, worst: int = 8,
                 cpu_every_s: float = 0.05, virtual: bool = False, state=None):
        self.period = float(period)
        self.split = split
        self.tags = tags if tags is not None else []
        self.limit = int(limit)
        self.n_worst = int(worst)
        self.virtual = bool(virtual)
        self.state = state  # () -> the daemon's state at the miss (RUNNING, FAULT, ...), or None
        self.cpu_every = max(1, int(round(cpu_every_s / self.period)))
        self.entries: list[dict] = []
        self.worst: list[dict] = []  # sorted by tick_us, longest first
        self._worst_min = 0.0  # [s] the shortest of the kept worst (0 until there are n_worst)
        self.counts = {c: {"events": 0, "periods": 0} for c in CAUSES}
        self.phases = {p: 0 for p in PHASES}  # long ticks by their longest phase
        self.overruns = 0
        self.skipped = 0
        self.t0 = None
        self._n = 0
        self.clocks = ThreadSched()
        self.gc = GcProbe()
        self.loop_tid = None

    # ---------------------------------------------------------------- the loop's thread
    def start(self) -> None:
        """On the loop's thread, before its first tick: the gc probe on, the thread clocks' baseline."""
        self.loop_tid = threading.get_native_id()
        if not self.virtual:
            self.gc.start()
            self.clocks.sample(time.monotonic(), delta=False)

    def stop(self) -> None:
        self.gc.stop()
        self.clocks.close()

    def note(self, tag: str) -> None:
        """What this tick did (from the tick's code): kept only if the tick is missed or among the worst."""
        self.tags.append(tag)

    def after(self, deadline: float, start: float, end: float, skipped: int) -> None:
        """The loop, after every tick: its deadline, wake-up and end [s, the loop's clock]; `skipped` the
        deadlines skipped after it, -1 when it did not overrun."""
        if self.t0 is None:
            self.t0 = deadline
        dur = end - start
        if skipped >= 0:
            self._miss(deadline, start, end, skipped)
        elif dur > self._worst_min:
            self._keep_worst(self._entry(deadline, start, end, 0, threads=False))
        self._n += 1
        if self._n >= self.cpu_every and not self.virtual:
            self._n = 0
            self.clocks.sample(time.monotonic(), delta=False)

    # ---------------------------------------------------------------- entries (rare)
    def _miss(self, deadline, start, end, skipped) -> None:
        self.overruns += 1
        self.skipped += skipped
        e = self._entry(deadline, start, end, skipped, threads=not self.virtual)
        c = self.counts[e["cause"]]
        c["events"] += 1
        c["periods"] += 1 + skipped
        if e["cause"] == TICK and e.get("phase"):
            self.phases[e["phase"]] += 1
        if len(self.entries) < self.limit:
            self.entries.append(e)
        if e["tick_us"] * 1e-6 > self._worst_min:
            self._keep_worst(e)

    def _keep_worst(self, e: dict) -> None:
        w = self.worst
        keys = [-x["tick_us"] for x in w]
        w.insert(bisect.bisect(keys, -e["tick_us"]), e)
        del w[self.n_worst:]
        if len(w) >= self.n_worst:
            self._worst_min = w[-1]["tick_us"] * 1e-6

    def _entry(self, deadline, start, end, skipped, threads: bool) -> dict:
        late, dur = max(0.0, start - deadline), end - start
        e = {"t_s": round(deadline - self.t0, 4), "at": deadline, "late_us": round(late * 1e6, 1),
             "tick_us": round(dur * 1e6, 1), "over_us": round((end - deadline - self.period) * 1e6, 1),
             "missed": 1 + skipped if skipped >= 0 else 0, "cause": WAKE if late >= dur else TICK,
             "tags": sorted(set(self.tags))}
        if self.state is not None:
            e["state"] = self.state()
        sp = self.split.last() if self.split is not None else None
        if sp is not None:
            e["split"] = sp
            ph = max(sp, key=lambda k: sp[k][0])
            e["phase"] = ph
            wall, cpu = sp[ph]
            e["waited_us"] = round(max(0.0, wall - cpu), 1)
        if not self.virtual:
            gcs = self.gc.within(deadline - self.period, end)
            if gcs:
                e["gc"] = [[round(d * 1e3, 2), g, "loop" if tid == threading.get_ident() else "other"]
                           for _, d, g, tid in gcs]
                e["tags"] = sorted(set(e["tags"]) | {"gc"})
        if threads:
            t_prev = self.clocks.t_last
            d = self.clocks.sample(time.monotonic())
            if d:
                top = sorted(((r + w, tid) for tid, (r, w) in d.items() if tid != self.loop_tid), reverse=True)[:3]
                e["threads"] = [[self.clocks.name(tid), round(d[tid][0] * 1e-6, 2), round(d[tid][1] * 1e-6, 2)]
                                for _, tid in top]
                r, w = d.get(self.loop_tid, (0, 0))
                e["loop_sched_ms"] = [round(r * 1e-6, 2), round(w * 1e-6, 2)]
                e["window_ms"] = round((time.monotonic() - t_prev) * 1e3, 1) if t_prev is not None else None
        return e

    # ---------------------------------------------------------------- any thread, the end of the run
    def report(self) -> dict:
        """The record as a document: counts (complete) and the entries (the first `limit`)."""
        return {"overruns": self.overruns, "skipped": self.skipped, "periods": self.overruns + self.skipped,
                "by_cause": {c: dict(v) for c, v in self.counts.items()},
                "long_tick_phase": {p: n for p, n in self.phases.items() if n},
                "entries": [dict(e) for e in self.entries], "kept": len(self.entries),
                "worst": [dict(e) for e in self.worst], "gc": self.gc.report(), "period_us": self.period * 1e6}


def with_host(rep: dict, wakes_t, wakes_late, period: float, min_s: float | None = None) -> dict:
    """The report with each late wake-up checked against cyclictest's wake-ups (time.monotonic, lateness [s]):
    `host` True when cyclictest woke late too (by at least min(late / 2, min_s), default half a period) in
    [deadline - period, deadline + late + period]; the counts per verdict in `late_wake_up`."""
    t = np.asarray(wakes_t, dtype=float)
    lat = np.asarray(wakes_late, dtype=float)
    order = np.argsort(t)
    t, lat = t[order], lat[order]
    floor = 0.5 * period if min_s is None else float(min_s)
    out = {**rep, "entries": [dict(e) for e in rep["entries"]]}
    verdict = {HOST: 0, OWN: 0}
    for e in out["entries"]:
        if e["cause"] != WAKE:
            continue
        late = e["late_us"] * 1e-6
        i0, i1 = np.searchsorted(t, [e["at"] - period, e["at"] + late + period])
        seen = float(lat[i0:i1].max()) if i1 > i0 else 0.0
        e["cyclictest_late_us"] = round(seen * 1e6, 1)
        e["host"] = bool(seen >= min(0.5 * late, floor))
        verdict[HOST if e["host"] else OWN] += 1
    out["late_wake_up"] = verdict
    return out


def summary(rep: dict, periods: int) -> str:
    """'missed 9 of 30000: 6 late wake-ups (4 host stall (cyclictest), 2 in the process), 3 long ticks
    (supervise 2, publish 1; tags switch 2)'."""
    bc = rep["by_cause"]
    n = rep["periods"]
    parts = []
    w = bc[WAKE]
    if w["events"]:
        v = rep.get("late_wake_up")
        sub = (" (" + ", ".join(f"{k} {c}" for k, c in v.items() if c) + (
            ", more not kept" if rep["kept"] < rep["overruns"] else "") + ")") if v else ""
        parts.append(f"{w['periods']} in {w['events']} late wake-ups{sub}")
    tk = bc[TICK]
    if tk["events"]:
        ph = ", ".join(f"{p} {c}" for p, c in sorted(rep["long_tick_phase"].items(), key=lambda x: -x[1]))
        tags = collections.Counter(x for e in rep["entries"] if e["cause"] == TICK for x in e["tags"])
        tg = ", ".join(f"{k} {c}" for k, c in tags.most_common(3))
        parts.append(f"{tk['periods']} in {tk['events']} long ticks ({ph}{'; ' + tg if tg else ''})")
    return f"missed {n} of {periods}" + (": " + "; ".join(parts) if parts else "")


def entry_text(e: dict) -> str:
    """One entry in a line: 't 12.345 s: long tick 2410 us (late 12 us), 2 periods, publish 2200 wall / 300 cpu
    [telemetry], gc 1.9 ms (other), busiest thread amrd-telemetry 2.1 ms of 50 ms'."""
    out = f"t {e['t_s']:.3f} s: {e['cause']} {e['tick_us']:.0f} us (late {e['late_us']:.0f} us), {e['missed']} periods"
    if e.get("host") is not None:
        out += f", cyclictest late {e.get('cyclictest_late_us', 0):.0f} us ({'host' if e['host'] else 'not the host'})"
    if e.get("phase"):
        w, c = e["split"][e["phase"]]
        out += f"; {e['phase']} {w:.0f} wall / {c:.0f} cpu"
    if e.get("tags"):
        out += " [" + ", ".join(e["tags"]) + "]"
    if e.get("state"):
        out += f" {e['state']}"
    if e.get("gc"):
        out += "; gc " + ", ".join(f"{ms:.1f} ms gen{g} ({who})" for ms, g, who in e["gc"])
    if e.get("threads"):
        out += f"; in the last {e.get('window_ms') or 0:.0f} ms, on a CPU / waiting for one: loop " + \
            "/".join(f"{x:.1f}" for x in e.get("loop_sched_ms", [0, 0])) + " ms, " + \
            ", ".join(f"{n} {r:.1f}/{w:.1f}" for n, r, w in e["threads"][:2])
    return out
