"""What the CAN link's receive and transmit halves share: the Sync ledger and the event sink.

SyncLedger: the Syncs this link sent (their count, the send wall time of the last few in a ring) and, per
node, the newest Sync its Feedback answered. The transmit half records each Sync it sends; the receive
half marks the Syncs a Feedback answers; the link counts a node missing when it left more than
safety.feedback_missed_syncs of the last Syncs unanswered. Freshness is counted in Syncs, not seconds: a
Feedback answers every Sync sent (on the same wall clock) before it was stamped.

Per-node counters (NODE_COUNTER_NAMES, what a field engineer reads to find a bad connector or node; `amrctl
nodes`): plain lists of ints indexed by node, incremented in place on the receive path and at each Sync,
never reset while the daemon runs. SyncLedger keeps `missed_syncs`; the receive half the others.

EventSink: the link's counters (one dict, read by BusReading) and its events (kind, message, detail),
rate-limited per kind; both halves report into it, read() takes the events of the tick.
"""
from __future__ import annotations

COUNTER_NAMES = (
    "tx_frames", "rx_frames", "tx_errors", "error_frames", "bus_off", "decode_errors", "unknown_frames",
    "short_frames", "encode_errors", "foreign_frames", "rx_overflow", "foreign_master_frames", "own_echo_frames",
    "rx_stale_frames", "rx_behind_budget",
)

#: per node, in the order of the status document's node rows (docs/amrctl.md, nodes):
#:   feedback_frames  Feedback frames of the node decoded (protocol 2: the one Feedback with the wheels)
#:   missed_syncs     Syncs the node's Feedback had not answered when the next Sync went out
#:   bad_frames       frames on the node's ids that could not be decoded: wrong length (short / long), a
#:                    value out of the DBC's range, a remote or CAN FD frame where a classic one belongs
#:   heartbeat_gaps   Heartbeats that came more than HEARTBEAT_GAP x the heartbeat period after the last one
#:   fault_reports    Feedback frames that raised a fault bit the node's previous Feedback did not have
#:   error_reports    Heartbeats whose error code changed to a non-zero value
NODE_COUNTER_NAMES = ("feedback_frames", "missed_syncs", "bad_frames", "heartbeat_gaps", "fault_reports",
                      "error_reports")
#: a Heartbeat later than this many heartbeat periods (firmware_protocol.HEARTBEAT_PERIOD_S) is a gap
HEARTBEAT_GAP = 2.5


class SyncLedger:
    """`count`: Syncs sent; `ring`: send wall time (time.time()) of Sync j at ring[j % len(ring)], the last
    missed + 2 of them; `answered[i]`: index of the newest Sync node i's Feedback answered (-1: none);
    `missed_syncs[i]`: Syncs node i had not answered when the next one went out."""

    def __init__(self, n: int, missed: int):
        self.missed = int(missed)
        self.count = 0
        self.ring = [0.0] * (self.missed + 2)
        self.answered = [-1] * n
        self.missed_syncs = [0] * n

    def sent(self, wall: float) -> None:
        """A Sync went out at wall time `wall` (taken before the send: every answer is stamped later); a
        node that had not answered the one before it has missed that one."""
        last = self.count - 1
        if last >= 0 and min(self.answered) < last:  # the usual case: every node answered, nothing to count
            missed = self.missed_syncs
            for i, a in enumerate(self.answered):
                if a < last:
                    missed[i] += 1
        self.ring[self.count % len(self.ring)] = wall
        self.count += 1

    def answer(self, i: int, tf: float) -> None:
        """Node i's Feedback stamped at wall time tf answers the newest Sync sent before tf."""
        s = self.count
        a = self.answered[i]
        if a >= s - 1:
            return
        ring = self.ring
        r = len(ring)
        if ring[(s - 1) % r] <= tf:  # the usual case: it answers the last Sync
            self.answered[i] = s - 1
            return
        lo = max(a + 1, s - r)
        j = s - 2
        while j >= lo and ring[j % r] > tf:
            j -= 1
        if j >= lo:
            self.answered[i] = j

    def missing(self, i: int) -> bool:
        """Node i left more than `missed` of the last Syncs unanswered."""
        return self.count - 1 - self.answered[i] > self.missed

    def any_missing(self) -> bool:
        return self.count - 1 - min(self.answered) > self.missed


class EventSink:
    """Counters and rate-limited events of one link."""

    def __init__(self):
        self.counters = dict.fromkeys(COUNTER_NAMES, 0)
        self.events: list = []
        self._last: dict = {}

    def event(self, now: float, kind: str, msg: str, detail=None, force: bool = False, every: float = 1.0) -> None:
        """Report (kind, msg, detail), at most one of `kind` per `every` s unless `force`."""
        last = self._last.get(kind)
        if force or last is None or now - last >= every:
            self._last[kind] = now
            self.events.append((kind, msg, detail or {}))

    def due(self, now: float, kind: str, every: float = 1.0) -> bool:
        """Whether an event of `kind` may be reported now: lets a hot path skip formatting a message that
        would be dropped."""
        last = self._last.get(kind)
        return last is None or now - last >= every

    def take(self) -> list:
        """The events since the last take()."""
        out, self.events = self.events, []
        return out

