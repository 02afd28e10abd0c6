"""The link's guards against the bus itself: another master on it, sends that fail, a bus as a whole.

Owns: own-echo records and foreign-master detection (a valid host frame this link did not send is
another master's; an EStop assertion another e-stop source: faults can_foreign_master /
can_foreign_estop for can.foreign_master_hold_s), send accounting (consecutive failures: can_tx;
the failure rate over safety.can_tx_failure_window_s: can_tx_rate), the bus as a whole (every node silent:
can_bus_silent; error-passive: can_bus_passive) and the names of latched node faults. State and verdicts only; the link sends, receives and reports.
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


class BusWatch:
    """The buses as wholes. `groups`: per bus (its channel, None for the one bus of a build without
    can.buses; the node indices on it). A bus whose every node left its last Syncs unanswered is silent (the
    bus, its cable, its power or the host: one cause), one fault `can_bus_silent` instead of a feedback and
    a heartbeat fault per node; a bus-off or error-passive controller likewise takes its nodes' silence on
    itself. On several buses the fault names the channel (`can_bus_silent:can1`). Nodes whose Feedback still
    arrives but answers old Syncs (by its Counter: amrd.io.can.shared.SyncLedger) are the same fault, one
    cause again (the bus's Syncs reaching the nodes late, or whatever runs them: the HIL's nodes' process);
    its event says they lag instead of naming a silence."""

    def __init__(self, groups: list, channel: str = "the CAN bus"):
        self.groups = [(ch, list(idx)) for ch, idx in groups]
        self.channel = str(channel)  # the one bus's name in messages
        self.multi = len(self.groups) > 1
        self.silent: set = set()  # channels silent at the last judgement

    def name(self, fault: str, ch) -> str:
        return f"{fault}:{ch}" if self.multi else fault

    def judge(self, now: float, missing: list, last_fb, off: set, passive: set, event,
              late=None) -> tuple[list, set]:
        """-> (bus fault names, indices of the nodes whose own feedback / heartbeat faults their bus
        explains). `missing[i]`: node i left too many Syncs unanswered; `last_fb[i]`: daemon time of its last
        Feedback; `off` / `passive`: channels bus-off / error-passive; `event`: the link's event report;
        `late[i]` (None: no node lags): Syncs since the one node i's newest Feedback answered when that
        Feedback arrived within the last Syncs (the node lags), else None (silent or on time)."""
        faults, quiet = [], set()
        for ch, idx in self.groups:
            silent = bool(idx) and all(missing[i] for i in idx)
            if silent:
                faults.append(self.name("can_bus_silent", ch))
                if ch not in self.silent:
                    ms = 1e3 * (now - max(float(last_fb[i]) for i in idx))
                    where = ch if ch is not None else self.channel
                    lags = [late[i] for i in idx if late[i] is not None] if late is not None else []
                    if lags:
                        event(now, "can_bus_silent", f"no node on {where} answers the recent Syncs: {len(lags)} of "
                              f"{len(idx)} still send Feedback, answering Syncs {min(lags)} or more old (by its "
                              f"counter): the nodes lag (what runs them, their bus or its load)",
                              {"channel": ch, "lag_syncs": min(lags), "silent_ms": round(ms, 1), "nodes": len(idx)},
                              force=True)
                    else:
                        event(now, "can_bus_silent", f"no feedback from any node on {where} for {ms:.0f} ms: bus, "
                              f"cable, power or the host", {"channel": ch, "silent_ms": round(ms, 1),
                                                             "nodes": len(idx)}, force=True)
                    self.silent.add(ch)
            else:
                self.silent.discard(ch)
            if ch in passive:
                faults.append(self.name("can_bus_passive", ch))
            if silent or ch in off or ch in passive:
                quiet.update(idx)
        return faults, quiet
