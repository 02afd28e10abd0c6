"""The robot on several CAN buses (`can.buses`): the build file, MultiBus (amrd/io/can/multi.py)
routing every frame id of both protocols by firmware_protocol.routing and merging the buses' frames, the
link's guards on each bus (a node that stops answering, a foreign master, bus-off, failed sends, the
trace), and busload's per-bus figures counted from the same routing."""
import json
import time

import can
import pytest

import firmware_protocol as fp
from amrd.build.config import ConfigError
from amrd.io.can.link import CanLink, CanSetupError, open_bus
from amrd.io.can.multi import MultiBus
from firmware_protocol import busload, codec_fd as fd
from firmware_protocol.routing import Router
from amrd.testing.buses import command, drain
from amrd.testing.inprocess import run_main
from amrd.testing.lockstep import standin_build as make_build
from amrd.testing.buses import virtual_channel

IDS = [1, 2, 3, 4, 9, 10, 11, 16]  # dual-n8 with nodes on both CommandHigh sides
BUSES = [{"channel": "can0", "nodes": [1, 2, 3, 4]}, {"channel": "can1", "nodes": [9, 10, 11, 16]}]


class Wired:
    """A MultiBus over fresh virtual channels, and a peer bus on each channel (what the nodes of that bus see)."""

    def __init__(self, groups, proto, names=("can0", "can1"), echo=False):
        self.chans = [virtual_channel("amrd-multi") for _ in groups]
        mine = [can.Bus(interface="virtual", channel=c, receive_own_messages=echo) for c in self.chans]
        self.peers = [can.Bus(interface="virtual", channel=c) for c in self.chans]
        self.bus = MultiBus(list(zip(names, mine)), Router(proto, groups), fd=proto is fd)

    def close(self):
        self.bus.shutdown()
        for p in self.peers:
            p.shutdown()


@pytest.fixture
def linked():
    """A protocol-2 link on two buses (nodes 1-4 on can0, 9, 10, 11, 16 on can1)."""
    b = make_build("dual-n8", can={"fd": True, "node_ids": IDS, "buses": BUSES})
    w = Wired([x["nodes"] for x in BUSES], fd)
    link = CanLink(b, bus=w.bus)
    link.open(0.0)
    yield b, link, w
    link.close()
    w.close()


def cmd(b):
    return command(b, yaw=0.1)


def answer(w, groups, now_wall=None, skip=()):
    """Every node answers the SyncCommand on its own bus with one Feedback carrying the Sync's counter (its tick
    mod 256, as a node echoes it; skip: nodes that stay silent)."""
    for peer, nodes in zip(w.peers, groups):
        syncs = [m for m in drain(peer) if m.arbitration_id == fd.SYNC_ID]
        if syncs:
            c = fd.decode(fd.SYNC_ID, bytes(syncs[-1].data)).tick & 0xFF
            for k in nodes:
                if k not in skip:
                    peer.send(fd.to_can_message(fp.FeedbackFD(k, 0.0, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, c)))


# ------------------------------------------------------------------ build file
def test_one_bus_stays_the_default():
    b = make_build("dual-n8", can={"fd": True})
    assert b.can.buses is None
    assert not isinstance(open_bus(b.section("can")), MultiBus)


def test_build_file_wires_the_nodes_to_buses():
    b = make_build("dual-n8", can={"fd": True, "node_ids": IDS, "buses": BUSES})
    assert [x["channel"] for x in b.can.buses] == ["can0", "can1"]
    assert [tuple(x["nodes"]) for x in b.can.buses] == [(1, 2, 3, 4), (9, 10, 11, 16)]


@pytest.mark.parametrize("buses, where, says", [
    ([{"channel": "can0", "nodes": [1, 2, 3, 4]}, {"channel": "can1", "nodes": [4, 5, 6, 7, 8]}],
     "can.buses[1].nodes", "node 4 is also on can.buses[0]"),
    ([{"channel": "can0", "nodes": [1, 2, 3, 4]}, {"channel": "can1", "nodes": [5, 6, 7]}],
     "can.buses", "node 8 is on no bus"),
    ([{"channel": "can0", "nodes": list(range(1, 9))}, {"channel": "can1", "nodes": []}],
     "can.buses[1].nodes", "needs at least one node"),
    ([{"channel": "can0", "nodes": [1, 2, 3, 4]}, {"channel": "can0", "nodes": [5, 6, 7, 8]}],
     "can.buses[1].channel", "each bus needs its own channel"),
    ([{"channel": "can0", "nodes": list(range(1, 9))}, {"channel": "can1", "nodes": [12]}],
     "can.buses[1].nodes", "node 12 is not a node of this build"),
    ([], "can.buses", "at least one bus"),
])
def test_build_validation_of_buses_is_one_line_naming_the_key(buses, where, says):
    with pytest.raises(ConfigError) as e:
        make_build("dual-n8", can={"buses": buses})
    lines = str(e.value).splitlines()
    assert len(lines) == 1 and f"{where}: " in lines[0] and says in lines[0], lines


def test_open_bus_on_several_buses_and_its_errors():
    b = make_build("dual-n8", can={"fd": True, "buses": [{"channel": virtual_channel(), "nodes": [1, 2, 3, 4]},
                                                        {"channel": virtual_channel(), "nodes": [5, 6, 7, 8]}]})
    bus = open_bus(b.section("can"))
    try:
        assert isinstance(bus, MultiBus) and bus.names == tuple(x["channel"] for x in b.can.buses)
        assert bus.protocol == can.CanProtocol.CAN_FD
    finally:
        bus.shutdown()
    with pytest.raises(CanSetupError, match="set their channels there"):
        open_bus(b.section("can"), channel="vcan7")
    sec = dict(b.section("can"), interface="socketcan",
               buses=[{"channel": "amrnosuch0", "nodes": [1, 2, 3, 4]}, {"channel": "amrnosuch1", "nodes": [5, 6, 7, 8]}])
    with pytest.raises(CanSetupError) as e:
        open_bus(sec)
    assert "amrnosuch0" in str(e.value) and len(str(e.value).splitlines()) == 1


# ------------------------------------------------------------------ routing
def _expected(name, groups):
    """Where each DBC message goes on a robot wired as `groups`, from the message name (the wiring rules)."""
    if name in ("EStop", "Sync", "SyncCommand", "Reset_All"):
        return set(range(len(groups)))
    if name == "CommandHigh":
        return {i for i, g in enumerate(groups) if any(9 <= k <= 16 for k in g)}
    k = int(name.rsplit("_", 1)[1])
    return {i for i, g in enumerate(groups) if k in g}


@pytest.mark.parametrize("version, groups", [(1, [range(1, 9), range(9, 16)]), (2, [range(1, 9), range(9, 17)]),
                                             (2, [range(1, 5), range(5, 9)])])
def test_every_frame_id_of_both_protocols_goes_to_its_buses(version, groups):
    p = fp.protocol(version)
    w = Wired(groups, p)
    try:
        for m in p.database().messages:
            frame = can.Message(arbitration_id=m.frame_id, data=bytes(m.length), is_extended_id=False, is_fd=version == 2)
            if not _expected(m.name, groups):  # e.g. CommandHigh without nodes 9..16: refused, on no bus
                with pytest.raises(can.CanOperationError, match="has a node"):
                    w.bus.send(frame)
            else:
                w.bus.send(frame)
            got = {i for i, peer in enumerate(w.peers) if [x.arbitration_id for x in drain(peer)] == [m.frame_id]}
            assert got == _expected(m.name, groups), m.name
        w.bus.send(can.Message(arbitration_id=0x555, data=b"\x01", is_extended_id=False))  # no protocol id: everywhere
        assert all(len(drain(peer)) == 1 for peer in w.peers)
    finally:
        w.close()


def test_a_frame_of_a_node_on_no_bus_is_refused_naming_the_buses():
    w = Wired([[1, 2], [3]], fd)
    try:
        with pytest.raises(can.CanOperationError, match=r"\(can0, can1\) has a node frame 0x185 is for"):
            w.bus.send(fd.to_can_message(fp.FeedbackFD(5, 0.0, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0)))
    finally:
        w.close()


# ------------------------------------------------------------------ receive
def test_recv_merges_the_buses_names_the_channel_and_does_not_starve_one():
    w = Wired([[1], [2]], fd)
    try:
        hb = [fd.to_can_message(fp.Heartbeat(k, fp.NodeState.OPERATIONAL, 0, 2)) for k in (1, 2)]
        for _ in range(50):
            w.peers[0].send(hb[0])  # a busy bus can0 ...
        w.peers[1].send(hb[1])  # ... and one frame on can1
        first = [w.bus.recv(timeout=0.0) for _ in range(2)]
        assert {m.channel for m in first} == {"can0", "can1"}  # round-robin: can1's frame is among the first two
        assert sum(1 for _ in iter(lambda: w.bus.recv(timeout=0.0), None)) == 49
        t = time.monotonic()
        assert w.bus.recv(timeout=0.05) is None  # bounded: no frame, back after the timeout
        assert 0.04 <= time.monotonic() - t < 1.0
    finally:
        w.close()


def test_own_echoes_of_each_bus_are_dropped_not_foreign():
    b = make_build("dual-n8", can={"fd": True, "node_ids": IDS, "buses": BUSES})
    w = Wired([x["nodes"] for x in BUSES], fd, echo=True)  # both buses return what this host sends
    link = CanLink(b, bus=w.bus)
    link.open(0.0)
    try:
        for t in range(3):
            link.write(cmd(b), t, t * 0.01)
            r = link.read(t * 0.01)
            assert "can_foreign_master" not in r.faults
        assert w.bus.own_echo_frames == 3 * 3  # SyncCommand on both buses, CommandHigh on can1
        assert link.counters["foreign_master_frames"] == 0
    finally:
        link.close()
        w.close()


# ------------------------------------------------------------------ the link on two buses
def test_link_sends_each_bus_its_frames(linked):
    b, link, w = linked
    link.write(cmd(b), 1, 0.0)
    a, c = [[type(fd.from_can_message(m)).__name__ for m in drain(p)] for p in w.peers]
    assert a == ["SyncCommand"] and c == ["CommandHigh", "SyncCommand"]
    assert link.ledger.count == 1 and link.counters["tx_frames"] == 2


def test_node_on_bus_b_that_stops_answering_is_node_feedback(linked):
    b, link, w = linked
    groups = [x["nodes"] for x in BUSES]
    k = link.fb_syncs
    for t in range(3):
        link.write(cmd(b), t, t * 0.01)
        answer(w, groups)
        assert link.read(t * 0.01).faults == []
    for t in range(3, 3 + k + 2):
        link.write(cmd(b), t, t * 0.01)
        answer(w, groups, skip={11})
        r = link.read(t * 0.01)
    assert r.faults == ["node11_feedback"]


def test_foreign_sync_on_bus_b_is_can_foreign_master(linked):
    b, link, w = linked
    link.write(cmd(b), 1, 0.0)
    for p in w.peers:
        drain(p)
    (arb, data), = fd.encode_tick(9, {})
    w.peers[1].send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=True))
    r = link.read(0.01)
    assert "can_foreign_master" in r.faults
    ev = [e for e in r.events if e[0] == "can_foreign_master"]
    assert ev and "can1" in ev[0][1] and ev[0][2]["channel"] == "can1"


def test_bus_off_on_bus_b_is_can_bus_off_naming_it(linked):
    b, link, w = linked
    w.peers[1].send(can.Message(is_error_frame=True, arbitration_id=0x040, data=bytes(8), is_extended_id=False))
    r = link.read(0.01)
    assert "can_bus_off" in r.faults
    assert [e[1] for e in r.events if e[0] == "can_bus_off"] == ["CAN controller is bus-off on can1"]


def test_failed_sends_on_bus_b_are_counted_and_named(linked):
    b, link, w = linked
    w.bus.buses[1].shutdown()  # can1's controller gone: every send there raises
    for t in range(link.tx_limit):
        link.write(cmd(b), t, t * 0.01)
    assert [type(fd.from_can_message(m)).__name__ for m in drain(w.peers[0])] == ["SyncCommand"] * link.tx_limit
    r = link.read(0.1)
    assert "can_tx" in r.faults and link.counters["tx_errors"] == 2 * link.tx_limit
    assert w.bus.tx_errors == {"can0": 0, "can1": 2 * link.tx_limit}
    assert any(e[0] == "can_tx_error" and "can1" in e[1] for e in r.events)


def test_trace_names_the_bus_of_every_frame(tmp_path):
    b = make_build("dual-n8", can={"fd": True, "node_ids": IDS, "buses": BUSES})
    w = Wired([x["nodes"] for x in BUSES], fd)
    path = tmp_path / "t.log"
    link = CanLink(b, bus=w.bus, trace=str(path))
    link.open(0.0)
    try:
        link.write(cmd(b), 1, 0.0)
        answer(w, [x["nodes"] for x in BUSES])
        link.read(0.01)
    finally:
        link.close()
        w.close()
    lines = [ln.split() for ln in path.read_text().splitlines()]
    seen = {(ln[1], ln[2].split("#")[0]) for ln in lines}
    assert ("can0", "010") in seen and ("can1", "010") in seen  # the SyncCommand on both buses
    assert ("can1", "011") in seen and ("can0", "011") not in seen  # CommandHigh on the bus of nodes 9..16
    assert ("can1", "190") in seen and ("can0", "181") in seen  # each Feedback from its own bus
    assert len(lines) == 3 + len(IDS)


# ------------------------------------------------------------------ busload per bus
def test_busload_per_bus_counts_what_multibus_puts_there():
    """16 nodes on two FD buses: the frames each bus carries in one tick (the host's set-point frames and every
    node's Feedback, sent through MultiBus on both sides) and its heartbeats are busload's figures of that bus."""
    groups = busload.split_nodes(16, 2)
    assert groups == [tuple(range(1, 9)), tuple(range(9, 17))]
    host, nodes = Wired(groups, fd), Wired(groups, fd)
    try:
        for arb, data in fd.encode_tick(3, {k: fp.Setpoint() for k in range(1, 17)}):
            host.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=True))
        for k in range(1, 17):
            nodes.bus.send(fd.to_can_message(fp.FeedbackFD(k, 0.0, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0)))
        tick = [len(drain(h)) + len(drain(n)) for h, n in zip(host.peers, nodes.peers)]
        for k in range(1, 17):
            nodes.bus.send(fd.to_can_message(fp.Heartbeat(k, fp.NodeState.OPERATIONAL, 0, 2)))
        hb = [len(drain(n)) for n in nodes.peers]
    finally:
        host.close()
        nodes.close()
    loads = busload.bus_loads(16, 500, fd=True, buses=2)
    assert [x.frames_per_tick for x in loads] == tick == [9, 10]
    # heartbeats at 10 Hz per node plus the e-stop repeat at 10 Hz on every bus
    assert [x.fixed_frames_per_s for x in loads] == [10.0 * (h + 1) for h in hb]


def test_busload_targets_met_on_two_fd_buses_not_on_one():
    for n, rate in ((16, 500), (8, 1000)):
        one = busload.summary(busload.bus_loads(n, rate, fd=True))
        two = busload.summary(busload.bus_loads(n, rate, fd=True, buses=2))
        assert one["load"] > 0.5 and two["load"] < 0.5 and len(two["buses"]) == 2
        assert two["load"] == max(x["load"] for x in two["buses"]) and two["max_rate_hz_at_50pct"] > rate
    out = run_main(busload.main, ["--fd", "--buses", "2", "16", "500", "--json"])
    d = json.loads(out.stdout)
    assert d["n_buses"] == 2 and round(100 * d["load"], 1) == 46.5 and d["buses"][0]["nodes"] == list(range(1, 9))
    bad = run_main(busload.main, ["--buses", "9", "8"])
    assert bad.returncode == 2 and "buses must be 1..n_nodes (8), got 9" in bad.stderr and "Traceback" not in bad.stderr


def test_every_node_of_bus_b_silent_is_one_fault_naming_can1_and_bus_a_stays_clean(linked):
    b, link, w = linked
    groups = [x["nodes"] for x in BUSES]
    for t in range(3):
        link.write(cmd(b), t, t * 0.01)
        answer(w, groups)
        assert link.read(t * 0.01).faults == []
    ev = []
    for t in range(3, 3 + link.fb_syncs + 2):
        link.write(cmd(b), t, t * 0.01)
        answer(w, groups, skip=set(BUSES[1]["nodes"]))
        r = link.read(t * 0.01)
        ev += [e for e in r.events if e[0] == "can_bus_silent"]
    assert len(ev) == 1 and ev[0][1].startswith("no feedback from any node on can1 for ")  # once, at its onset
    assert ev[0][1].endswith(" ms: bus, cable, power or the host") and ev[0][2]["channel"] == "can1"
    assert r.faults == ["can_bus_silent:can1"]


def test_error_passive_bus_b_is_its_own_fault_naming_can1(linked):
    b, link, w = linked
    w.peers[1].send(can.Message(is_error_frame=True, arbitration_id=0x004, data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0]),
                                is_extended_id=False))
    r = link.read(0.01)
    assert r.faults == ["can_bus_passive:can1"]
    assert [e[2]["channel"] for e in r.events if e[0] == "can_bus_passive"] == ["can1"]
