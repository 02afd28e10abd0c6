"""The tick's CAN frames in one call per bus (amrd.io.can.fasttx.many_transmitter, CanSender's batched send) put
on the bus the bytes the frame-by-frame path puts there, in the same order, for both protocols, with a calibration,
on the robot's SocketCAN (a stand-in socket), the HIL's SocketBus and two SocketBus as a MultiBus; a send the
kernel stops part way (a full buffer after k frames, a bus whose buffer is full) is counted as the frame-by-frame
path counts it; the Sync ledger keeps the Sync's time, taken before the call that carries it."""
import socket
import time

import numpy as np
import pytest

import test_can_fasttx as tx  # the stand-in wires and the calibrated robots of the send path's tests
from amrd.io.can import fasttx, heldio
from amrd.io.can import tx as can_tx
from amrd.runtime.ports import ActuatorCommand

WIRES = {"socketcan": ("socketcan", False), "socketbus": ("socketbus", False), "multibus": ("socketbus", True)}


class Choice:
    """The link's choice of a many-transmitter, watched: the buses in `per_frame` get none (their link sends frame
    by frame, as before); every other bus's is counted, `calls` the number of frames of each of its calls."""

    def __init__(self):
        self.per_frame = set()
        self.calls = []
        self.chosen = []

    def __call__(self, bus):
        if id(bus) in self.per_frame:
            return None
        many = REAL_MANY(bus)
        self.chosen.append(many)
        if many is None:
            return None

        def counted(frames, is_fd, brs):
            self.calls.append(len(frames))
            return many(frames, is_fd, brs)
        return counted


REAL_MANY = can_tx.many_transmitter


@pytest.fixture
def per_frame(monkeypatch, raw_socketcan):
    choice = Choice()
    monkeypatch.setattr(can_tx, "many_transmitter", choice)
    return choice


raw_socketcan = tx.raw_socketcan


def pair(fd: bool, wiring: str, per_frame: Choice, build=None):
    """(batched wire, its link, frame-by-frame wire, its link) of the same robot."""
    kind, two = WIRES[wiring]
    b = build or tx.robot(fd, two)
    out = []
    for batched in (True, False):
        w = tx.Wire(b, kind)
        w.forbid_python_can_send()
        if not batched:
            per_frame.per_frame.add(id(w.bus))
        link = tx.CanLink(b, bus=w.bus)
        link.open(0.0)
        out += [w, link]
    return out


def close(*things):
    for t in things:
        t.close()


def ticks(b, n: int):
    rng = np.random.default_rng(5)
    for t in range(n):
        c = ActuatorCommand(rng.uniform(-8, 8, b.n), rng.uniform(-70, 70, b.n_w), rng.random(b.n) < 0.5, t % 3 > 0)
        yield 65533 + t, c  # the Tick / Counter roll over


@pytest.mark.parametrize("wiring", list(WIRES))
@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_the_batched_send_puts_the_per_frame_bytes_in_one_call_per_bus(fd, wiring, per_frame):
    b = tx.robot(fd, WIRES[wiring][1])
    wb, lb, wp, lp = pair(fd, wiring, per_frame, b)
    try:
        for k, (tick, c) in enumerate(ticks(b, 6)):
            lb.write(c, tick, 0.01 * k)
            lp.write(c, tick, 0.01 * k)
            got, want = wb.frames(), wp.frames()
            assert got == want and sum(map(len, got)) >= (2 if fd else 9)
        assert per_frame.calls == [2 if fd else 9] * 6  # one call a tick
        if wiring == "multibus":  # each bus of it through its own one-call sender
            assert all("many_sender" in m.__qualname__ for m in wb.bus._manys), wb.bus._manys
        for lk in (lb, lp):
            assert lk.counters["tx_errors"] == 0 and lk.ledger.count == 6
        assert lb.counters["tx_frames"] == lp.counters["tx_frames"] == 6 * (2 if fd else 9)
    finally:
        close(lb, lp, wb, wp)


def test_one_datagram_a_tick_on_the_hils_bus_and_one_sendmmsg_on_socketcan(per_frame, monkeypatch):
    b = tx.robot(False, False)
    wb, lb, wp, lp = pair(False, "socketbus", per_frame, b)
    try:
        cmd = ActuatorCommand(np.zeros(b.n), np.zeros(b.n_w), np.zeros(b.n, bool), True)
        lb.write(cmd, 1, 0.0)
        lp.write(cmd, 1, 0.0)
        datagrams = [[], []]
        for got, w in zip(datagrams, (wb, wp)):
            while True:
                try:
                    got.append(w.peers[0].recv(4096, socket.MSG_DONTWAIT))
                except BlockingIOError:
                    break
        assert [len(d) for d in datagrams] == [1, 9]
    finally:
        close(lb, lp, wb, wp)
    if not heldio.sendmany_available():
        pytest.skip("no sendmmsg in this C library")
    calls = []
    real = heldio.HeldSocket.sendmany
    monkeypatch.setattr(heldio.HeldSocket, "sendmany", lambda self, *a: (calls.append(a[2:]), real(self, *a))[1])
    wb, lb, wp, lp = pair(False, "socketcan", per_frame, b)
    try:
        lb.write(cmd, 1, 0.0)
        assert calls == [(9, 0)] and len(wb.frames()[0]) == 9
    finally:
        close(lb, lp, wb, wp)


def squeeze(w, room: int):
    """Fill the stand-in socket's send buffer, then take `room` frames off its peer: the next sends find room
    for that many (every frame the same size) and a full buffer after them."""
    s = w.ends[0].socket
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    for _ in range(1000):
        try:
            s.send(b"\0" * 16, socket.MSG_DONTWAIT)
        except BlockingIOError:
            break
    for _ in range(room):
        w.peers[0].recv(64)


def account(link):
    c = link.counters
    ev = [e[1] for e in link.read(0.0).events if e[0] == "can_tx_error"]
    return c["tx_frames"], c["tx_errors"], link.tx.txa.consecutive, link.ledger.count, ev


@pytest.mark.parametrize("held", [True, False], ids=["sendmmsg", "no_held_calls"])
@pytest.mark.parametrize("room", [0, 4, 8, 9])
def test_a_full_buffer_after_k_frames_is_counted_as_the_per_frame_path_counts_it(room, held, per_frame, monkeypatch):
    """Without the held calls (AMRD_HELD_IO=0, no C library) the batched path is a loop of the one-frame send."""
    if not held:
        monkeypatch.setattr(heldio, "_CALLS", None)
    b = tx.robot(False, False)
    wb, lb, wp, lp = pair(False, "socketcan", per_frame, b)
    try:
        cmd = ActuatorCommand(np.full(b.n, 0.2), np.full(b.n_w, 3.0), np.zeros(b.n, bool), True)
        for w in (wb, wp):
            squeeze(w, room)
        for lk in (lb, lp):
            lk.write(cmd, 7, 0.0)
        assert [m.__qualname__.split(".")[0] for m in per_frame.chosen] == [
            "socketcan_many_sender" if held and heldio.sendmany_available() else "looped_sender"]
        got, want = wb.frames(), wp.frames()
        assert got == want
        assert sum(f != b"\0" * 16 for f in got[0]) == room  # the filler, then the tick's frames that fit
        a, p = account(lb), account(lp)
        assert a == p, (a, p)
        assert a[:2] == (room, 9 - room) and a[3] == (1 if room == 9 else 0)
        if room < 9:
            assert a[2] == 9 - room and "Transmit buffer full" in a[4][0]
    finally:
        close(lb, lp, wb, wp)


def test_a_multibus_with_one_full_bus_counts_and_names_it_as_the_per_frame_path(per_frame):
    b = tx.robot(False, True)  # can0: 3 nodes, can1: 5 nodes; the Sync on both
    wb, lb, wp, lp = pair(False, "multibus", per_frame, b)
    try:
        filler = bytes(8) + (0x7FF).to_bytes(4, "little") + bytes(2)  # a SocketBus record: id 0x7FF, no data
        for w in (wb, wp):  # can1's buffer full of filler: none of the tick's frames fit
            s = w.ends[1].sock
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
            for _ in range(1000):
                try:
                    s.send(filler, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    break
        cmd = ActuatorCommand(np.zeros(b.n), np.zeros(b.n_w), np.zeros(b.n, bool), True)
        for lk in (lb, lp):
            lk.write(cmd, 3, 0.0)
        got, want = wb.frames(), wp.frames()
        assert got == want and len(got[0]) == 4  # can0: its 3 nodes' Commands and the Sync
        assert set(got[1]) == {filler[8:]}  # can1: the filler alone
        a, p = account(lb), account(lp)
        assert a == p, (a, p)
        assert a[:2] == (3, 6) and a[3] == 0  # can0's Commands went; can1's and the Sync (on can1 too) did not
        assert "send failed on can1" in a[4][0]
        assert wb.bus.tx_errors == wp.bus.tx_errors == {"can0": 0, "can1": 6}
    finally:
        close(lb, lp, wb, wp)


@pytest.mark.parametrize("wiring", ["socketbus", "socketcan"])
def test_the_ledger_has_the_syncs_time_taken_before_the_call(wiring, per_frame):
    b = tx.robot(True, False)
    wb, lb, wp, lp = pair(True, wiring, per_frame, b)
    try:
        cmd = ActuatorCommand(np.zeros(b.n), np.zeros(b.n_w), np.zeros(b.n, bool), True)
        t0 = time.time()
        lb.write(cmd, 9, 0.0)
        t1 = time.time()
        assert lb.ledger.count == 1 and lb.ledger.number[0] == 9
        wall = lb.ledger.ring[0]
        assert t0 <= wall <= t1
        if wiring == "socketbus":  # the record's stamp, taken in the call, is not before it
            rec = wb.peers[0].recv(4096)
            assert np.frombuffer(rec[:8], "<f8")[0] >= wall
    finally:
        close(lb, lp, wb, wp)


def test_send_many_of_a_bus_without_one_is_none_and_the_link_sends_frame_by_frame():
    import can

    v = can.Bus(interface="virtual", channel="amrd-batched-none")
    try:
        assert fasttx.many_transmitter(v) is None
    finally:
        v.shutdown()


def test_bench_tx_measures_both_ways_on_socketcan_and_the_hils_bus():
    """`amrd bench`'s tx_us_per_tick: CanSender.write of paper-n8's classic tick, frame by frame and batched, on
    the SocketCAN stand-in and the HIL's bus (every frame sent, or it raises)."""
    from amrd.bench.tx import bench_tx

    res = bench_tx(quick=True)
    assert set(res) == {"socketcan", "socketbus"}
    for r in res.values():
        assert r["frames"] == 9 and r["ticks"] == 2000 and r["per_frame"] > 0 and r["batched"] > 0
        assert r["ratio"] == pytest.approx(r["batched"] / r["per_frame"], rel=0.01)


class Refusing:
    """A member bus whose every send fails (a full queue), with an echo (its own frames may come back)."""

    receive_own_messages = True
    channel_info = "refusing"

    def send_raw(self, arb, data, is_fd=False, bitrate_switch=False):
        import can

        raise can.CanOperationError("Transmit buffer full")


def test_multibus_send_many_keeps_send_raws_counts_echoes_and_errors_frame_for_frame():
    """MultiBus.send_many against send_raw() frame by frame on twin MultiBus: a bus that echoes (python-can's
    virtual bus with its own frames returned), a bus that refuses every frame, a node no bus carries: the same
    frames on each bus in the same order, the same echo records, tx_errors, failed frames and their errors."""
    import can
    import firmware_protocol as fp
    from firmware_protocol.routing import Router

    from amrd.io.can.multi import MultiBus

    proto = fp.protocol(1)
    groups = [[1, 2], [3, 4]]  # node 5 on no bus
    frames = [fp.encode(fp.Command(n, 0.1 * n, (1.0, -1.0), 0.0, True, 7)) for n in (1, 3, 5, 2, 4)]
    frames.append(fp.encode(fp.Sync(7)))
    seen, results = [], []
    for batched in (True, False):
        tag = f"amrd-batched-multi-{batched}"
        echoing = can.Bus(interface="virtual", channel=tag, receive_own_messages=True)
        peer = can.Bus(interface="virtual", channel=tag)
        mb = MultiBus([("can0", echoing), ("can1", Refusing())], Router(proto, groups))
        failed = {}
        try:
            if batched:
                try:
                    mb.send_many(frames)
                except fasttx.SendManyError as e:
                    failed = {k: str(err) for k, err in e.failures}
            else:
                for k, (arb, data) in enumerate(frames):
                    try:
                        mb.send_raw(arb, data)
                    except can.CanOperationError as e:
                        failed[k] = str(e)
            got = []
            for _ in range(len(frames) + 1):
                m = peer.recv(0.0)
                if m is None:
                    break
                got.append((m.arbitration_id, bytes(m.data)))
            seen.append(got)
            results.append((failed, dict(mb.tx_errors), [list(e) if e is not None else None for e in mb._echo]))
        finally:
            mb.shutdown()
            peer.shutdown()
    assert seen[0] == seen[1] == [frames[0], frames[3], frames[5]]  # can0: nodes 1, 2 and the Sync, in order
    assert results[0] == results[1], results
    failed, errors, echoes = results[0]
    assert sorted(failed) == [1, 2, 4, 5] and "no bus of can.buses" in failed[2] and "can1" in failed[5]
    assert errors == {"can0": 0, "can1": 3} and echoes[0] == seen[0]
