"""The Sync ledger places each Feedback on the Sync its Counter names (amrd/io/can/shared.py, SyncLedger), both
protocols on one bus and on two (can.buses): a node answering with the counter of the Sync just sent is on time;
a node whose Feedback arrives at once (a fresh receive stamp) but names a Sync more than
safety.feedback_missed_syncs old is nodeK_feedback (a whole bus of them: can_bus_silent, naming the lag);
the counter's wrap from 255 to 0 is no fault; a Feedback that arrives a few Syncs late with the counter of the
Sync it answers is no fault; a node reporting ESTOP (its counter held by the protocol) is its ESTOP fault alone.

The nodes are the test's: it reads the frames the link sent on each bus (classic: each node's Command counter;
FD: the SyncCommand's tick mod 256) and answers on the node's bus with the counter of the Sync it chooses."""
import can
import pytest

import firmware_protocol as fp
from amrd.io.can.link import CanLink
from amrd.io.can.multi import MultiBus
from amrd.io.can.shared import SyncLedger
from amrd.testing.buses import command, drain, virtual_channel
from amrd.testing.lockstep import standin_build as make_build
from firmware_protocol.routing import Router

GROUPS = ([1, 2, 3, 4], [5, 6, 7, 8])  # two buses: paper-n8's nodes 1-4 on can0, 5-8 on can1
HB_EVERY = 10  # a Heartbeat from every node every this many Syncs (well within heartbeat_timeout_s)


class Rig:
    """paper-n8's CanLink (protocol 2 when `fd`) on one virtual bus or two (`two`), a peer bus per channel (what
    that bus's nodes see), and per Sync j the counter each node would echo answering it (`counters[j][nid]`)."""

    def __init__(self, fd: bool, two: bool, tick0: int = 0):
        self.p = fp.protocol(2 if fd else 1)
        self.fd = fd
        if two:
            chans = [virtual_channel("amrd-ledger") for _ in GROUPS]
            buses = [{"channel": c, "nodes": g} for c, g in zip(chans, GROUPS)]
            self.b = make_build("paper-n8", can={"fd": fd, "buses": buses})
            mine = [can.Bus(interface="virtual", channel=c) for c in chans]
            bus = MultiBus(list(zip(chans, mine)), Router(self.p, [list(g) for g in GROUPS]), fd=fd)
            self.groups = list(GROUPS)
        else:
            self.b = make_build("paper-n8", can={"fd": fd})
            chans = [self.b.can.channel]
            bus = can.Bus(interface="virtual", channel=chans[0])
            self.groups = [list(self.b.node_ids)]
        self.chans = chans
        self.bus = bus
        self.peers = [can.Bus(interface="virtual", channel=c) for c in chans]
        self.link = CanLink(self.b, bus=bus)
        self.link.open(0.0)
        self.k = self.link.fb_syncs
        self.counters: list[dict] = []
        self.tick0 = tick0
        self.held: dict = {}  # node -> counter it keeps echoing (ESTOP: no Command applied)

    def close(self) -> None:
        self.link.close()
        self.bus.shutdown()
        for p in self.peers:
            p.shutdown()

    def step(self, answer, faults=fp.Fault.NONE):
        """One tick: the link writes (Sync j), each bus's nodes read their frames, node `nid` answers with the
        counter of Sync answer(nid, j) (None: silent) and Fault flags faults(nid) (if callable), then the link
        reads. Returns the reading (BusReading)."""
        j = len(self.counters)
        now = 0.01 * (j + 1)
        self.link.write(command(self.b, yaw=0.1), self.tick0 + j, now)
        got = {}
        for peer, nodes in zip(self.peers, self.groups):
            for m in drain(peer):
                msg = self.p.from_can_message(m)
                if isinstance(msg, fp.Command):
                    got[msg.node] = msg.counter
                elif isinstance(msg, fp.SyncCommand):
                    for nid in nodes:
                        got[nid] = msg.tick & 0xFF  # protocol 2: every slot's counter is the tick mod 256
        assert sorted(got) == sorted(self.b.node_ids), got
        self.counters.append(got)
        for peer, nodes in zip(self.peers, self.groups):
            for nid in nodes:
                src = answer(nid, j)
                if src is None:
                    continue
                f = faults(nid) if callable(faults) else faults
                c = self.held.get(nid, self.counters[src][nid])
                if self.fd:
                    out = fp.FeedbackFD(nid, 0.0, 0.0, fp.PitchState.GROUNDED, f, c)
                else:
                    out = fp.Feedback(nid, 0.0, 0.0, fp.PitchState.GROUNDED, f, c)
                peer.send(self.p.to_can_message(out))
                if j % HB_EVERY == 0:
                    st = fp.NodeState.ESTOP if f & fp.Fault.ESTOP else fp.NodeState.OPERATIONAL
                    peer.send(self.p.to_can_message(fp.Heartbeat(nid, st, 0, self.p.PROTOCOL_VERSION)))
        return self.link.read(now)


CROSS = pytest.mark.parametrize("fd, two", [(False, False), (False, True), (True, False), (True, True)],
                                ids=["classic-1bus", "classic-2bus", "fd-1bus", "fd-2bus"])


@pytest.fixture
def rig(request):
    rigs = []

    def make(fd, two, tick0=0):
        r = Rig(fd, two, tick0)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def on_time(nid, j):
    return j


@CROSS
def test_nodes_answering_with_the_counter_of_the_sync_just_sent_are_on_time(rig, fd, two):
    r = rig(fd, two)
    for _ in range(3 * r.k):
        assert r.step(on_time).faults == []
    assert r.link.ledger.missed_syncs == [0] * 8 and r.link.counters["rx_frames"] > 0


@CROSS
def test_a_node_answering_old_syncs_with_fresh_stamps_is_node_feedback(rig, fd, two):
    """Node 6 answers every Sync at once (its frame stamped after the Sync just sent, as the HIL's lagging nodes'
    were) but with the counter of a Sync k + 2 older: it has not answered the last k Syncs."""
    r = rig(fd, two)
    lag = r.k + 2

    def lagging(nid, j):
        return max(0, j - lag) if nid == 6 else j

    seen = [r.step(lagging).faults for _ in range(lag + r.k + 5)]
    assert seen[0] == [] and seen[-1] == ["node6_feedback"], seen[-1]
    first = next(i for i, f in enumerate(seen) if f)
    assert r.k <= first <= lag + 1, (first, seen)  # as soon as its answers are more than k Syncs behind
    assert r.link.node_table(1.0)[5]["missed_syncs"] > 0


@CROSS
def test_a_whole_bus_answering_old_syncs_is_can_bus_silent_naming_the_lag(rig, fd, two):
    """Every node of the last bus answers promptly with counters 2k Syncs old: one bus fault (the nodes' common
    cause: their bus or the host that runs them), and its event says the Feedback still arrives."""
    r = rig(fd, two)
    late = set(r.groups[-1])
    lag = 2 * r.k

    def lagging(nid, j):
        return max(0, j - lag) if nid in late else j

    events = []
    for _ in range(lag + 5):
        rd = r.step(lagging)
        events += [e for e in rd.events if e[0] == "can_bus_silent"]
    name = f"can_bus_silent:{r.chans[-1]}" if two else "can_bus_silent"
    assert rd.faults == [name]  # not a node fault each
    assert len(events) == 1, events  # once, at its onset
    msg, detail = events[0][1], events[0][2]
    n = len(late)
    assert f"no node on {r.chans[-1]} answers the recent Syncs: {n} of {n} still send Feedback" in msg, msg
    assert r.k < detail["lag_syncs"] <= r.k + 2 and detail["nodes"] == n


@CROSS
def test_counter_wrap_from_255_to_0_is_no_fault(rig, fd, two):
    """Classic: the Command counter wraps after the 255th write; FD: the tick mod 256 (from tick 65500: the
    16-bit tick wraps too). Every node on time across the wrap; one node a few Syncs late across it as well."""
    r = rig(fd, two, tick0=65500)

    def answer(nid, j):
        return max(0, j - 3) if nid == 2 else j

    for j in range(270):
        assert r.step(answer).faults == [], j
    wrapped = [c[1] for c in r.counters]
    assert 255 in wrapped and 0 in wrapped and wrapped.index(0) > wrapped.index(255)


@CROSS
def test_a_feedback_arriving_syncs_late_with_its_syncs_counter_is_no_fault(rig, fd, two):
    """A flooded queue: every node's Feedback arrives (and is stamped) k - 2 Syncs after the Sync it answers,
    with that Sync's counter: k - 2 behind, not more than k, no fault; and none is credited a newer Sync."""
    r = rig(fd, two)
    d = r.k - 2

    def delayed(nid, j):
        return j - d if j >= d else None

    for j in range(d):
        r.step(delayed)
    for j in range(3 * r.k):
        assert r.step(delayed).faults == [], j
    s = r.link.ledger.count - 1
    assert r.link.ledger.answered == [s - d] * 8


@CROSS
def test_a_node_in_estop_holding_its_counter_is_its_estop_fault_not_feedback(rig, fd, two):
    """A node in ESTOP applies no Command (firmware_protocol.node): its Counter stays; it still answers every
    Sync, so its fault is what it reports, not a missing Feedback."""
    r = rig(fd, two)
    for _ in range(3):
        assert r.step(on_time).faults == []
    r.held[3] = r.counters[-1][3]
    for _ in range(3 * r.k):
        faults = r.step(on_time, faults=lambda nid: fp.Fault.ESTOP if nid == 3 else fp.Fault.NONE).faults
    assert "node3_feedback" not in faults and not any(f.startswith("can_bus_silent") for f in faults)
    assert "node3_estop" in faults, faults


def test_the_ledger_places_counters_across_a_sync_that_did_not_go_out_and_bounds_them_by_the_stamp():
    """SyncLedger alone: the write of Command number 4 lost its Sync (a failed send), so numbers 1, 2, 3, 5, 6, 7
    are Syncs 0..5. A counter is placed on the Sync of its number (of the newest before it, for the lost one);
    a counter never sent, or one that would name a Sync after the stamp's, is the stamp's Sync."""
    led = SyncLedger(1, 10)
    for j, number in enumerate((1, 2, 3, 5, 6, 7)):
        led.sent(100.0 + 0.01 * j, number)
    after = 100.0 + 0.05 + 0.001  # stamped after the last Sync
    placed = []
    for c in (3, 4, 6, 7):
        led.answered[0] = -1
        led.answer(0, after, c)
        placed.append(led.answered[0])
    assert placed == [2, 2, 4, 5]
    led.answered[0] = -1
    led.answer(0, after, 0)  # a node that applied no Command yet: counter 0, never sent
    assert led.answered[0] == 5
    led.answered[0] = -1
    led.answer(0, 100.025, 7)  # stamped between Syncs 2 and 3: it cannot answer Sync 5 (numbers 7 - 256k: never sent)
    assert led.answered[0] == 2


def test_a_lag_of_256_syncs_or_more_reads_as_its_remainder():
    """The 8-bit counter names a Sync modulo 256 (the limit the stamp's bound makes explicit): a Feedback with
    the counter of Sync 300 read after Sync 599 is placed 44 Syncs back, not 299."""
    led = SyncLedger(1, 10)
    for j in range(600):
        led.sent(100.0 + 0.01 * j, j + 1)
    led.answer(0, 100.0 + 6.0, (300 + 1) & 0xFF)
    assert led.count - 1 - led.answered[0] == 299 - 256
