"""Why the daemon left RUNNING in a HIL run: the host or the daemon.

  Canary(period_s, threshold_s)       an in-process thread sampling its own wake-up lateness; the wake-ups
                                      later than threshold_s are stalls
  canary_period(build)                its period: a tenth of the witness threshold, never under the control period
  stalls_from_wakes(t, late, thr, w)  wake-ups (time, lateness [s]) of a witness -> its stalls
  TripLog(daemon).poll()              every transition out of RUNNING, from the daemon's own events
  attribute(trips, stalls, ...)       each trip's cause (pure)
  by_cause(trips)                     {cause: count}

A trip's cause is `host_stall` when a witness saw a stall overlapping the trip's window — from the
longest silence a daemon guard waits for (pose_timeout_s, k missed Syncs, loop_stall_s) before the trip to
`slack_s` after it —, otherwise the daemon's own reason: the guard that stopped it (`loop_stall`,
`pose_stale`, ...) or the fault's reason (`CAN fault: node3_feedback`). The witnesses: cyclictest, a
separate process on the same host (`amrd.bench.cyclictest`, verbose), and the canary thread. The canary shares
the daemon's interpreter lock, so it also sees a stall of this process's own making (a thread or a garbage
collection that holds the lock); when cyclictest ran and saw nothing, a stall only the canary saw is
`process_stall`: the process's, not the host's, and judged like the daemon's own (`witness` says which
saw what; `daemon_cause` keeps the daemon's reason).

The rig's own nodes are a witness too (`nodes`: the spans in which they acted on a Sync more than two periods
after it was sent, `hil.world.servo_timing` lag_intervals): a feedback fault of the daemon (`can_bus_silent`,
`nodeK_feedback`: the nodes answer old Syncs) in such a span, with no host stall, is `rig_behind`: the rig's
simulated nodes could not keep up, and the daemon named it as it must on a robot. It is the rig's, not the
daemon's; a report names it instead of passing it.
"""
from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

HOST_STALL = "host_stall"
PROCESS_STALL = "process_stall"
RIG_BEHIND = "rig_behind"
FEEDBACK_FAULTS = ("can_bus_silent", "_feedback")  # what the daemon names when its nodes answer old Syncs
SLACK_S = 0.05  # after the trip: the witnesses' wake-up times are known to a few ms (cyclictest's start-up)
MAX_STALLS = 100_000  # bound on what a witness keeps
CANARY_RESOLUTION = 0.1  # the canary's period as a share of the witness threshold
LISTED = 50  # stalls listed per witness in the metrics


@dataclass(frozen=True)
class Stall:
    t0: float  # when the witness should have woken (time.monotonic)
    t1: float  # when it did
    witness: str  # "cyclictest" | "canary"

    @property
    def ms(self) -> float:
        return (self.t1 - self.t0) * 1e3


def stalls_from_wakes(t, lateness, threshold_s: float, witness: str) -> list[Stall]:
    """The wake-ups at times `t` later than `threshold_s` -> [Stall(t - lateness, t)]."""
    out = []
    for ti, li in zip(t, lateness):
        if li > threshold_s:
            out.append(Stall(float(ti) - float(li), float(ti), witness))
            if len(out) >= MAX_STALLS:
                break
    return out


def witness_threshold(build) -> float:
    """A witness's wake-up this late is a stall: half the daemon's loop_stall_s (a stall that cannot have
    caused a guard's trip is not counted); 50 ms with the guard off."""
    lim = build.safety.loop_stall_s
    return 0.5 * (lim if lim is not None else 0.1)


def canary_period(build) -> float:
    """How often the canary wakes [s]: CANARY_RESOLUTION (a tenth) of the witness threshold, never shorter than
    the control period. Its purpose is to see stalls longer than the threshold (50 ms at the default
    loop_stall_s of 0.1 s), not the loop's period: each wake-up takes the interpreter lock the daemon's loop
    shares, so at the control period (1 kHz: 1000 a second) it collided with the ticks it witnesses. A stall
    of the threshold plus one period is always seen; its start is known to one period (5 ms by default), a
    tenth of the slack the attribution already allows (SLACK_S)."""
    return max(1.0 / float(build.rate_hz), CANARY_RESOLUTION * witness_threshold(build))


def canary_cpus(build):
    """The canary's CPUs: the loop's (realtime.cpu_affinity) where the build puts the daemon's own lock-taking
    threads there (realtime.helper_cpus: loop), else None (as started). The canary takes the interpreter lock
    the loop shares at every wake-up; on another CPU, preempted there while it holds it (the HIL's nodes run
    there), it held the loop up mid-tick; on the loop's CPU it runs only while the loop sleeps.
    AMRD_HIL_CANARY_ANY=1 leaves it where it was started (the A/B of docs/performance.md)."""
    rt = build.section("realtime")
    if os.environ.get("AMRD_HIL_CANARY_ANY") == "1":
        return None
    if rt.get("helper_cpus") != "loop":
        return None
    return list(rt.get("cpu_affinity") or []) or None


def lookback_s(build) -> float:
    """How long before a trip a stall can have caused it: the longest silence a daemon guard waits for."""
    saf = build.section("safety")
    k = saf["feedback_missed_syncs"]
    fb = (k / build.rate_hz) if k is not None else saf["feedback_timeout_s"]
    return max(saf["pose_timeout_s"], fb, saf["loop_stall_s"] or 0.0) + 2.0 / build.rate_hz


class Canary:
    """A thread that sleeps to absolute deadlines `period_s` apart (time.monotonic; the runs use
    `canary_period(build)`) and keeps the wake-ups later than `threshold_s` as stalls; after one, it resumes from
    the next deadline in the future.
    `start()`, `stop()` (bounded join); `stalls`, `max_lateness_s`, `wakes`. The stalls are kept in an
    array of `capacity` (t0, t1) rows allocated (and written) at the start: a loaded host's thousands of
    stalls over a soak do not grow this process, whose memory the soak judges as the daemon's."""

    def __init__(self, period_s: float, threshold_s: float, capacity: int = MAX_STALLS, cpus=None):
        self.period, self.threshold = float(period_s), float(threshold_s)
        self.cpus = sorted(cpus) if cpus else None  # where the thread runs (None: as started)
        self._stalls = np.zeros((max(1, int(capacity)), 2))
        self._stalls.fill(0.0)  # resident now, not page by page as stalls come
        self._n = 0
        self.max_lateness_s = 0.0
        self.wakes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def stalls(self) -> list[Stall]:
        return [Stall(float(a), float(b), "canary") for a, b in self._stalls[: self._n]]

    def start(self) -> None:
        self._thread = threading.Thread(target=self._main, name="hil-canary", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout)

    def _main(self) -> None:
        if self.cpus:
            try:
                os.sched_setaffinity(0, self.cpus)  # this thread only
            except (AttributeError, OSError):
                self.cpus = None
        clock, p = time.monotonic, self.period
        nxt = clock() + p
        while not self._stop.is_set():
            dt = nxt - clock()
            if dt > 0:
                time.sleep(dt)
            now = clock()
            late = now - nxt
            self.wakes += 1
            if late > self.max_lateness_s:
                self.max_lateness_s = late
            if late > self.threshold and self._n < self._stalls.shape[0]:
                self._stalls[self._n] = (nxt, now)
                self._n += 1
            nxt += p
            if nxt <= now:
                nxt = now + p - ((now - nxt) % p)


class TripLog:
    """The daemon's transitions out of RUNNING, read from its events (`daemon.events`, a bounded deque:
    poll at least every few hundred events). Each trip: t (the daemon's clock), t_s (since the daemon
    opened), state (where it went), reason (the daemon's), guard (the guard that stopped it, if one did)."""

    def __init__(self, daemon):
        self.d = daemon
        self.trips: list[dict] = []
        self._last = None  # the last event seen (held, so its identity stays unique)

    def poll(self) -> None:
        d = self.d
        try:
            if d.events and d.events[-1] is self._last:
                return
        except IndexError:
            return
        evs = list(d.events)  # one C-level copy: atomic against the loop's thread
        start = 0
        for i in range(len(evs) - 1, -1, -1):
            if evs[i] is self._last:
                start = i + 1
                break
        t_open = d.t_open or 0.0
        for i in range(start, len(evs)):
            e = evs[i]
            det = e.get("detail") or {}
            if e.get("kind") != "state" or det.get("from") != "RUNNING":
                continue
            guard = None  # a controlled stop: the guard event "<guard>: <reason>" just before the transition
            g = evs[i - 1] if i > 0 else {}
            why = det.get("reason", "")
            if g.get("kind") == "guard" and (g.get("detail") or {}).get("guard") and str(g.get("msg", "")).endswith(why):
                guard = g["detail"]["guard"]
            t_s = float(e.get("t") or 0.0)
            # the reason interned: a storm of trips of one kind (every node's heartbeat lost) keeps one string
            self.trips.append({"t": t_open + t_s, "t_s": round(t_s, 3), "state": det.get("to"),
                               "reason": sys.intern(str(det.get("reason", ""))), "guard": guard})
        if evs:
            self._last = evs[-1]


def attribute(trips: list[dict], stalls: list[Stall], lookback: float, slack: float = SLACK_S,
              cyclictest_ran: bool = False) -> list[dict]:
    """Each trip with `cause`, `witness` (the witnesses that saw a stall in its window) and `stall_ms` (the
    longest of those stalls). With cyclictest_ran, only cyclictest's stalls make a host_stall; the canary's
    alone make a process_stall."""
    out = []
    for tr in trips:
        a, b = tr["t"] - lookback, tr["t"] + slack
        seen = [s for s in stalls if s.t1 >= a and s.t0 <= b]
        behind = [s for s in seen if s.witness == "nodes"]
        seen = [s for s in seen if s.witness != "nodes"]
        host = [s for s in seen if s.witness == "cyclictest"] if cyclictest_ran else seen
        own = tr.get("guard") or tr.get("reason") or "?"
        feedback = any(f in str(tr.get("reason", "")) for f in FEEDBACK_FAULTS)
        cause = (HOST_STALL if host else PROCESS_STALL if seen else RIG_BEHIND if behind and feedback else own)
        seen += behind
        res = {**tr, "cause": cause, "daemon_cause": own,
               "witness": sorted({s.witness for s in seen}),
               "stall_ms": round(max(s.ms for s in seen), 1) if seen else 0.0}
        out.append(res)
    return out


def by_cause(trips: list[dict]) -> dict:
    out: dict = {}
    for tr in trips:
        out[tr["cause"]] = out.get(tr["cause"], 0) + 1
    return out


def host_only(trips: list[dict]) -> bool:
    """Every trip was the host's (True for none)."""
    return all(tr["cause"] == HOST_STALL for tr in trips)


__all__ = ["HOST_STALL", "PROCESS_STALL", "RIG_BEHIND", "Stall", "Canary", "TripLog", "stalls_from_wakes", "witness_threshold", "canary_period", "canary_cpus", "lookback_s",
           "attribute", "by_cause", "host_only"]


def split_at_end(trips: list[dict], t_end: float | None) -> tuple[list[dict], list[dict]]:
    """(the trips up to t_end, the ones after it: the run's teardown, which no witness covers)."""
    if t_end is None:
        return list(trips), []
    return [t for t in trips if t["t"] <= t_end], [t for t in trips if t["t"] > t_end]


def run_trips(drive, build) -> tuple[list[dict], dict]:
    """A finished drive's trips, attributed, and what each witness saw: {witness: {stalls, max_ms}}; the
    trips after the measured run (`drive.t_end`) are listed in the second's `after_end`, not attributed."""
    thr = witness_threshold(build)
    stalls: list[Stall] = []
    seen: dict = {}
    t_open = drive.rig.daemon.t_open or 0.0

    def listed(ss):  # (since the daemon opened [s], how long [ms]) of the first LISTED
        return [[round(s.t0 - t_open, 3), round(s.ms, 1)] for s in ss[:LISTED]]

    can = getattr(drive, "canary", None)
    if can is not None:
        cs = can.stalls
        stalls += cs
        seen["canary"] = {"stalls": len(cs), "max_ms": round(can.max_lateness_s * 1e3, 1),
                          "wakes": can.wakes, "period_ms": round(can.period * 1e3, 3), "at": listed(cs)}
    ct = getattr(drive, "cyclictest", None)
    ct_ran = ct is not None and ct.wakes is not None
    if ct_ran:
        t, late = ct.wakes
        cs = stalls_from_wakes(t, late, thr, "cyclictest")
        stalls += cs
        seen["cyclictest"] = {"stalls": len(cs), "max_ms": round(float(late.max()) * 1e3, 1) if len(late) else 0.0,
                              "wakes": int(len(late)), "at": listed(cs)}
    lags = (getattr(drive, "servo_timing", None) or {}).get("lag_intervals")
    if lags:
        cs = [Stall(float(t0), float(t1), "nodes") for t0, t1 in lags]
        stalls += cs
        seen["nodes"] = {"lags": len(cs), "max_ms": round(max(s.ms for s in cs), 1), "at": listed(cs)}
    seen["threshold_ms"] = round(thr * 1e3, 1)
    drive.trips.poll()
    during, after = split_at_end(drive.trips.trips, getattr(drive, "t_end", None))
    trips = attribute(during, stalls, lookback_s(build), cyclictest_ran=ct_ran)
    seen["after_end"] = [{k: v for k, v in t.items() if k != "t"} for t in after]
    for tr in trips:
        tr.pop("t", None)  # the daemon's clock: meaningless outside the run (t_s is since the daemon opened)
    return trips, seen
