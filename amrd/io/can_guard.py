"""The link's guards against the bus itself: another master on it, and sends that fail.

Owns: own-echo records and foreign-master detection (a valid host frame this link did not send is
another master's; an EStop assertion another e-stop source: faults can_foreign_master /
can_foreign_estop for can.foreign_master_hold_s), send accounting (consecutive failures: can_tx;
the failure rate over safety.can_tx_failure_window_s: can_tx_rate) and the names of latched node
faults. State and verdicts only; the link sends, receives and reports.
"""
from __future__ import annotations

import collections
import math

import firmware_protocol as fp


class TxAccount:
    """Send accounting over the link's counters (`tx_frames`, `tx_errors`): the consecutive failures
    and one snapshot (now, sends, failures) per write(), the first the last at or before the window's
    start."""

    def __init__(self, counters: dict, limit: int, rate_limit: float, window_s: float):
        self.counters = counters
        self.limit = limit
        self.rate_limit = rate_limit
        self.window_s = window_s
        self.consecutive = 0
        self.t_open = None
        self.hist: collections.deque = collections.deque()

    def opened(self, now: float) -> None:
        self.t_open = now
        self.mark(now)

    def mark(self, now: float) -> None:
        c = self.counters
        h = self.hist
        snap = (now, c["tx_frames"] + c["tx_errors"], c["tx_errors"])
        if h and h[-1][0] == now:
            h[-1] = snap
        else:
            h.append(snap)
        lo = now - self.window_s
        while len(h) > 1 and h[1][0] <= lo:
            h.popleft()

    def window(self) -> tuple[int, int]:
        """(sends, failures) since the first snapshot of the window."""
        c = self.counters
        sends, fails = c["tx_frames"] + c["tx_errors"], c["tx_errors"]
        if self.hist:
            _, s0, f0 = self.hist[0]
            sends, fails = sends - s0, fails - f0
        return sends, fails

    def rate_bad(self, now: float) -> bool:
        """More than can_tx_failure_rate of the sends of the last window failed, judged once the
        link has been open a whole window (so a short burst at start is not a rate)."""
        if self.t_open is None or now - self.t_open < self.window_s:
            return False
        sends, fails = self.window()
        return fails > 0 and fails > self.rate_limit * sends

    def stuck(self) -> bool:
        """can_tx: safety.can_tx_error_limit consecutive sends failed."""
        return self.consecutive >= self.limit


class ForeignWatch:
    """Own echoes and other masters. `echo`: the bus may return this socket's own frames, so the last
    frames sent are kept in `sent` and a received host frame equal to one of them is its echo (each
    sent frame matches once). `master_t` / `estop_t`: daemon clock of the last foreign master frame /
    EStop assertion."""

    def __init__(self, hold_s: float, n: int):
        self.hold_s = hold_s
        self.echo = False
        self.sent: collections.deque = collections.deque(maxlen=3 * (n + 2))
        self.master_t = -math.inf
        self.estop_t = -math.inf

    def master_active(self, now: float) -> bool:
        return now - self.master_t <= self.hold_s

    def estop_active(self, now: float) -> bool:
        return now - self.estop_t <= self.hold_s

    def host_frame(self, m, msg, now: float, counters: dict, event, due) -> bool:
        """A valid host message (Sync / Command / EStop / Reset: a node would act on it). Returns
        True when it is the echo of a frame this link sent; otherwise it is another master's (an
        EStop assertion: another e-stop source), noted for the fault, and False. `event` / `due`:
        the link's rate-limited event reporting."""
        kind = type(msg).__name__
        if self.echo:
            key = (m.arbitration_id, bytes(m.data))
            try:
                self.sent.remove(key)
            except ValueError:
                pass
            else:
                counters["own_echo_frames"] += 1
                return True
        counters["foreign_master_frames"] += 1
        if kind == "EStop" and msg.active:
            first = now - self.estop_t > self.hold_s
            self.estop_t = now
            name, what = "can_foreign_estop", "an EStop assertion"
        else:
            first = now - self.master_t > self.hold_s
            self.master_t = now
            name, what = "can_foreign_master", f"a {kind} frame (0x{m.arbitration_id:03X})"
        if first or due(now, name):
            on = f" {m.channel}" if m.channel else ""  # several buses (can.buses): which one
            event(now, name, f"another master on the CAN bus{on}: {what} this daemon did not send",
                  {"kind": kind, "arbitration_id": int(m.arbitration_id), "channel": m.channel,
                   "foreign_master_frames": counters["foreign_master_frames"]}, force=first)
        return False


def fault_names(f) -> str:
    """Latched node fault bits as `a|b` (the suffix of nodeK_faults:...)."""
    return "|".join(m.name.lower() for m in fp.Fault if m.value and (f & m) == m)
