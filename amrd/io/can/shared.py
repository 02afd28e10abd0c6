"""What the CAN link's receive and transmit halves share: the Sync ledger and the event sink.

SyncLedger: the Syncs this link sent (their count; of the last few hundred in a ring: the send wall time and
the Command number in effect) and, per node, the newest Sync its Feedback answered. The transmit half records
each Sync it sends with the number of the Commands in effect at it (protocol 1: the write's Command counter,
unwrapped, the same for every node; protocol 2: the Sync's tick), the receive half places each Feedback on the
Sync it answers, the link counts a node missing when it left more than safety.feedback_missed_syncs of the
last Syncs unanswered. Freshness is counted in Syncs, not seconds.

How a Feedback is placed: its Counter (8 bits) names the Command in effect at the node (firmware_protocol:
protocol 1 the counter of the Command applied at the Sync it answers, protocol 2 that Sync's tick mod 256),
so it answers the newest Sync, at most 255 before the stamp's Sync (the newest Sync sent before the frame's
receive stamp: a node answers after the Sync, never before), whose Command number has that counter. A
node that answers Sync k while Sync k + 50 is out has answered Sync k, however fresh the stamp. The stamp's
Sync itself when the counter cannot be placed: a counter this link never sent (a node that applied no
Command yet), or a node that reports FAULT / ESTOP (it holds its last Command by the protocol, so its counter
names that Command, not a Sync; the receive half passes no counter then). A lag of 256 Syncs or more reads
as its remainder mod 256: the stamp bounds it, the counter cannot tell.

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


#: Syncs whose Command number the ledger keeps at least: the Feedback's counter has 8 bits, so it names one of
#: the last 256
COUNTER_SPAN = 256


class SyncLedger:
    """`count`: Syncs sent; `ring`: send wall time (time.time()) of Sync j at ring[j % len(ring)] and `number`:
    the Command number in effect at it (its low 8 bits the counter a node answering it echoes), of the last
    max(missed + 2, COUNTER_SPAN); `answered[i]`: index of the newest Sync node i's Feedback answered (-1:
    none); `heard[i]`: the stamp's Sync of node i's newest Feedback placed on an older Sync (-1: none, or every
    one placed on its stamp's Sync); `missed_syncs[i]`: Syncs node i had not answered when the next one went
    out."""

    def __init__(self, n: int, missed: int):
        self.missed = int(missed)
        self.count = 0
        r = max(self.missed + 2, COUNTER_SPAN)
        self.ring = [0.0] * r
        self.number = [-1] * r
        self.answered = [-1] * n
        self.heard = [-1] * n
        self.missed_syncs = [0] * n

    def sent(self, wall: float, number: int) -> None:
        """A Sync went out at wall time `wall` (taken before the send: every answer is stamped later) with the
        Commands of number `number` in effect (protocol 1: the write's Command counter unwrapped, protocol 2:
        the tick); a node that had not answered the one before it has missed that one."""
        last = self.count - 1
        if last >= 0 and min(self.answered) < last:  # the usual case: every node answered, nothing to count
            missed = self.missed_syncs
            for i, a in enumerate(self.answered):
                if a < last:
                    missed[i] += 1
        r = self.count % len(self.ring)
        self.ring[r] = wall
        self.number[r] = int(number)
        self.count += 1

    def counter(self) -> int:
        """The counter (8 bits) a Feedback answering the last Sync carries (-1: no Sync yet)."""
        return self.number[(self.count - 1) % len(self.ring)] & 0xFF if self.count else -1

    def answer(self, i: int, tf: float, counter: int | None = None) -> None:
        """Node i's Feedback stamped at wall time tf with Counter `counter` answers the newest Sync, at most 255
        before the stamp's Sync (the newest Sync sent before tf), whose Command number has that counter; the
        stamp's Sync for a counter never sent or `counter` None (a node holding its last Command: FAULT /
        ESTOP). Bounded: a scan of the ring for the stamp's Sync, a bisection of 256 for the counter's."""
        s = self.count
        a = self.answered[i]
        if a >= s - 1:
            return
        ring = self.ring
        r = len(ring)
        j = s - 1
        lo = max(a + 1, s - r)
        while j >= lo and ring[j % r] > tf:
            j -= 1
        if j < lo:
            return  # stamped before every Sync after the one it answered last: nothing newer answered
        if counter is None:
            self.answered[i] = j
            return
        number = self.number
        top = number[j % r]
        u = top - ((top - counter) & 0xFF)  # the newest Command number up to the stamp's Sync with this counter
        k = j - (top - u)  # its Sync when every Sync in between went out
        first = max(0, j - 0xFF)
        if k < first or number[k % r] != u:  # a Sync that did not go out in between, or a counter never sent
            if number[first % r] > u:
                if first:
                    self.heard[i] = j
                    return  # older than the last 256 Syncs: nothing newer answered
                k = j  # a counter this link never sent: the stamp's Sync
            else:  # the newest Sync from `first` whose number is at most u (numbers grow with the Syncs)
                lo, hi = first, j
                while lo < hi:
                    mid = (lo + hi + 1) // 2
                    if number[mid % r] <= u:
                        lo = mid
                    else:
                        hi = mid - 1
                k = lo
        if k < j:
            self.heard[i] = j
        if k > a:
            self.answered[i] = k

    def missing(self, i: int) -> bool:
        """Node i left more than `missed` of the last Syncs unanswered."""
        return self.count - 1 - self.answered[i] > self.missed

    def late(self, i: int) -> bool:
        """Node i's Feedback still arrives (one stamped within the last `missed` Syncs) but answers an older
        Sync: the node lags, it is not silent."""
        return self.count - 1 - self.heard[i] <= self.missed and self.heard[i] > self.answered[i]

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

