"""The soak's own bookkeeping: the process's resident memory every `rss_every_s`, and the operator's
recovery replayed after a trip, so that one guard or fault does not end the soak.

A trip (the daemon out of RUNNING) is recorded (time, state, reason, faults), then reset, trajectory and
start are sent. Lock-step: commands apply at the next tick, so they are sent once and judged at the next
sample; real time: bounded waits until RUNNING. At most MAX_RECOVERIES are recorded; the daemon itself
is unchanged."""
from __future__ import annotations

import threading
import time

from amrd import payloads

from hil.procs.child import rss_kb

MAX_RECOVERIES = 1000
SERIES_POINTS = 30  # the RSS samples kept in the JSON: a step at a trip or a steady slope tell apart
WARMUP_S = 120.0  # the growth judged after the warm-up: imports, caches and zenoh's buffers settle in it


def growth_after_warmup(samples: list, warmup_s: float = WARMUP_S) -> dict:
    """{from_s, kb}: growth of the (t, kB) samples from the first one at t >= warmup_s to the last
    (the whole series when the run is shorter than the warm-up)."""
    if not samples:
        return {"from_s": None, "kb": 0}
    after = [s for s in samples if s[0] >= warmup_s] or samples
    return {"from_s": round(float(after[0][0]), 1), "kb": int(after[-1][1] - after[0][1])}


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

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass

    def summary(self, published: int | None = None) -> dict:
        """The counts; `published` (the daemon's own telemetry seq at the end) for the tail never seen."""
        with self._lock:
            out = {"received": self.received, "lost": self.lost, "reordered": self.reordered,
                   "unparsed": self.bad, "first_seq": self.first, "last_seq": self.last}
        if published is not None:
            out["published"] = int(published)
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
    def __init__(self, rig, trajectory: dict, lockstep: bool, rss_every_s: float):
        self.rig, self.trajectory, self.lockstep, self.rss_every_s = rig, trajectory, lockstep, rss_every_s
        self.rss: list[tuple[float, int]] = []  # (wall s since the start, kB)
        self.recoveries: list[dict] = []
        self.telemetry = None if lockstep else TelemetryWatch(rig.session, rig.build.zenoh.robot)

    def sample(self, t_wall: float, tau: float) -> None:
        """After a tick (lock-step) or a poll (real time): t_wall wall seconds and tau motion seconds in."""
        if not self.rss or t_wall - self.rss[-1][0] >= self.rss_every_s:
            self.rss.append((t_wall, rss_kb()))
        if self.lockstep:
            self._recover_lockstep(tau)
        else:
            self._recover_realtime(t_wall)

    def _trip(self, t: float) -> dict:
        d = self.rig.daemon
        return {"t_s": round(t, 3), "state": d.state, "reason": d.fault_reason or d.stop_reason,
                "faults": list(d.faults)}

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
            entry["replies"] = replies
        self.recoveries.append(entry)
