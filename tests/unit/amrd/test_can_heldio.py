"""The CAN link's non-blocking socket calls that keep the interpreter lock (amrd.io.can.heldio): the same bytes,
ancillary data and errors as Python's socket calls (one datagram a call, and a batch of them in one recvmmsg),
and no hand-over of the lock to a waiting thread."""
from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import threading
import time

import pytest

from amrd.io.can import heldio

pytestmark = pytest.mark.skipif(not heldio.available(), reason="no C library with recv/send/recvmsg here")


def test_datagrams_go_and_come_as_pythons_socket_calls_carry_them():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        ha, hb = heldio.HeldSocket(a, 256), heldio.HeldSocket(b, 256)
        assert hb.recv() is None  # nothing waits: None, never blocking
        rng = random.Random(7)
        for k in range(300):
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 200)))
            if k % 2:
                assert ha.send(data) == len(data)
                assert b.recv(256) == data  # Python's read of a held send
            else:
                a.send(data)
                assert hb.recv() == data  # a held read of Python's send
        ha.send(b"x" * 300)
        assert hb.recv() == b"x" * 256  # a longer datagram is cut at the buffer's size, as recv(size) cuts it
    finally:
        a.close()
        b.close()


def test_a_full_buffer_and_a_closed_peer_raise_as_socket_send_does():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    a.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    ha = heldio.HeldSocket(a, 64)
    try:
        with pytest.raises(BlockingIOError):
            for _ in range(100_000):  # bounded: the buffer fills after a few hundred datagrams
                ha.send(b"y" * 64)
        b.close()
        with pytest.raises(OSError) as e:
            for _ in range(100_000):
                ha.send(b"z")
        assert not isinstance(e.value, BlockingIOError) and e.value.errno
    finally:
        a.close()
        b.close()


def test_recvmsg_gives_the_ancillary_data_socket_recvmsg_gives():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        rx.setsockopt(socket.SOL_SOCKET, 35, 1)  # SO_TIMESTAMPNS: the kernel's receive stamp, as on a CAN socket
        space = socket.CMSG_SPACE(16)
        h = heldio.HeldSocket(rx, 72, space)
        assert h.recvmsg() is None
        for data in (b"first", b"second frame"):
            tx.sendto(data, rx.getsockname())
        end = time.monotonic() + 2.0
        got = None
        while got is None and time.monotonic() < end:
            got = h.recvmsg()
        assert got is not None
        rx.settimeout(2.0)
        ref = rx.recvmsg(72, space)
        assert got[0] == b"first" and ref[0] == b"second frame"
        assert [(lv, ty, len(p)) for lv, ty, p in got[1]] == [(lv, ty, len(p)) for lv, ty, p in ref[1]]
        assert got[1][0][:2] == (socket.SOL_SOCKET, 35)
        sec = int.from_bytes(got[1][0][2][:8], sys.byteorder)
        assert abs(sec - time.time()) < 5.0  # a real stamp of now, read from the right place
        assert got[2] == ref[2]
    finally:
        rx.close()
        tx.close()


def _kernel_stamped_pairs(n: int, kind=socket.SOCK_DGRAM):
    """n AF_UNIX pairs (sender, receiver) whose receivers get the kernel's SO_TIMESTAMPNS stamp on each datagram."""
    pairs = [socket.socketpair(socket.AF_UNIX, kind) for _ in range(n)]
    for _, rx in pairs:
        rx.setsockopt(socket.SOL_SOCKET, 35, 1)
    return pairs


def _stamp(anc) -> float:
    (level, kind, payload), = [c for c in anc if c[1] == 35]
    assert level == socket.SOL_SOCKET and len(payload) == 16
    sec, nsec = int.from_bytes(payload[:8], sys.byteorder), int.from_bytes(payload[8:], sys.byteorder)
    assert 0 <= nsec < 1_000_000_000
    return sec + nsec * 1e-9


@pytest.mark.skipif(not heldio.batch_available(), reason="no recvmmsg here")
def test_recvmmsg_gives_the_datagrams_ancillary_data_and_flags_recvmsg_gives():
    """The same datagrams sent to two kernel-stamped sockets: one call of HeldBatch.recvmmsg takes at most BATCH
    of them, the rest the next, then []; each as Python's recvmsg gives it (bytes, cut length, MSG_TRUNC, the
    stamp's control message), its stamp the kernel's of its own sending."""
    (a, b), (c, d) = _kernel_stamped_pairs(2)
    space = socket.CMSG_SPACE(16)
    try:
        batch = heldio.HeldBatch(b, 72, space)
        assert batch.recvmmsg() == []  # nothing waits: [], never blocking
        rng = random.Random(3)
        sent = [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 72))) for _ in range(heldio.BATCH + 9)]
        sent[5] = b"L" * 100  # longer than the buffer: cut, MSG_TRUNC
        t0 = time.time()
        for data in sent:
            a.send(data)
            c.send(data)
        t1 = time.time()
        first, second = batch.recvmmsg(), batch.recvmmsg()
        assert (len(first), len(second), batch.recvmmsg()) == (heldio.BATCH, 9, [])
        refs = []
        for got, data in zip(first + second, sent):
            ref = d.recvmsg(72, space, socket.MSG_DONTWAIT)
            assert got[0] == ref[0] == data[:72]
            assert got[2] == ref[2] and bool(got[2] & socket.MSG_TRUNC) == (len(data) > 72)
            assert [(lv, ty, len(p)) for lv, ty, p in got[1]] == [(lv, ty, len(p)) for lv, ty, p in ref[1]]
            refs.append(_stamp(ref[1]))
        # each datagram's own stamp, read from its own control area: the kernel stamps at the send, and each
        # datagram went to this socket just before the reference socket, so the two sets of stamps interleave
        stamps = [_stamp(g[1]) for g in first + second]
        assert t0 - 1e-6 <= stamps[0] and refs[-1] <= t1 + 1e-6
        assert all(s < r < s_next for s, r, s_next in zip(stamps, refs, stamps[1:] + [t1 + 1.0]))
    finally:
        for s in (a, b, c, d):
            s.close()


@pytest.mark.skipif(not heldio.batch_available(), reason="no recvmmsg here")
@pytest.mark.parametrize("space, messages, cut", [(socket.CMSG_SPACE(16) + socket.CMSG_SPACE(12), 2, False),
                                                  (socket.CMSG_SPACE(16), 1, True), (0, 0, True)],
                         ids=["two_messages", "cut", "none"])
def test_recvmmsg_with_several_or_cut_control_messages_lists_them_as_recvmsg(space, messages, cut):
    """A socket that also passes the sender's credentials (two control messages a datagram), one whose control
    buffer holds only one of them (MSG_CTRUNC) and one without a control buffer: the control messages and flags
    of Python's recvmsg."""
    (a, b), (c, d) = _kernel_stamped_pairs(2)
    try:
        for s in (b, d):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        batch = heldio.HeldBatch(b, 64, space, count=4)
        for k in range(6):
            a.send(bytes([k]) * 3)
            c.send(bytes([k]) * 3)
        got = batch.recvmmsg() + batch.recvmmsg()
        assert len(got) == 6 and batch.recvmmsg() == []
        for k, g in enumerate(got):
            ref = d.recvmsg(64, space, socket.MSG_DONTWAIT)
            assert g[0] == ref[0] == bytes([k]) * 3 and g[2] == ref[2]
            assert [(lv, ty, len(p)) for lv, ty, p in g[1]] == [(lv, ty, len(p)) for lv, ty, p in ref[1]]
            creds = [p for lv, ty, p in g[1] if ty == socket.SCM_CREDENTIALS]
            assert creds == [p for lv, ty, p in ref[1] if ty == socket.SCM_CREDENTIALS]  # pid, uid, gid: exact
        assert all((len(g[1]), bool(g[2] & socket.MSG_CTRUNC)) == (messages, cut) for g in got)
    finally:
        for s in (a, b, c, d):
            s.close()


@pytest.mark.skipif(not heldio.batch_available(), reason="no recvmmsg here")
def test_recvmmsg_stamped_gives_the_stamp_a_parse_of_the_ancillary_data_gives():
    """recvmmsg_stamped on a kernel-stamped socket: each record's stamp as float seconds, the one its own control
    message holds (the stamps of two sockets fed in turn interleave); with a second control message (the
    sender's credentials), the ancillary list as recvmmsg gives it; with that one cut, the stamp and MSG_CTRUNC."""
    space = socket.CMSG_SPACE(16)
    (a, b), (c, d) = _kernel_stamped_pairs(2)
    try:
        stamped, plain = heldio.HeldBatch(b, 72, space, count=8), heldio.HeldBatch(d, 72, space, count=8)
        assert stamped.recvmmsg_stamped() == []
        t0 = time.time()
        for k in range(12):
            c.send(bytes([k]))
            a.send(bytes([k]))
        got, ref = stamped.recvmmsg_stamped() + stamped.recvmmsg_stamped(), plain.recvmmsg() + plain.recvmmsg()
        assert [g[0] for g in got] == [r[0] for r in ref] == [bytes([k]) for k in range(12)]
        assert [g[2] for g in got] == [r[2] for r in ref]
        assert all(type(g[1]) is float for g in got)
        refs = [_stamp(r[1]) for r in ref]
        assert t0 - 1e-6 <= refs[0] and all(r < g[1] < r_next for r, g, r_next in zip(refs, got, refs[1:] + [t0 + 60]))
        b.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)  # the sender's credentials too: two control messages
        both = heldio.HeldBatch(b, 72, space + socket.CMSG_SPACE(12), count=8)
        a.send(b"x")
        (data, anc, flags), = both.recvmmsg_stamped()
        assert data == b"x" and sorted(ty for _, ty, _ in anc) == [socket.SCM_CREDENTIALS, 35] and not flags
        a.send(b"y")  # in a buffer for the stamp alone: the stamp whole, the credentials cut (MSG_CTRUNC)
        (data, ts, flags), = stamped.recvmmsg_stamped()
        assert data == b"y" and type(ts) is float and abs(ts - time.time()) < 5.0 and flags & socket.MSG_CTRUNC
        with pytest.raises(ValueError, match="HeldBatch control 16 is too small for a stamp: at least 32"):
            heldio.HeldBatch(b, 72, 16).recvmmsg_stamped()
    finally:
        for s in (a, b, c, d):
            s.close()


@pytest.mark.skipif(not heldio.batch_available(), reason="no recvmmsg here")
def test_recvmmsg_errors_are_recvmsgs_and_a_bad_count_is_named():
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)  # never connected: the receive fails
    try:
        with pytest.raises(OSError) as ref:
            s.recvmsg(16, 0, socket.MSG_DONTWAIT)
        with pytest.raises(OSError) as got:
            heldio.HeldBatch(s, 16).recvmmsg()
        assert not isinstance(got.value, BlockingIOError) and got.value.errno == ref.value.errno
        with pytest.raises(ValueError, match="HeldBatch count must be at least 1, not 0"):
            heldio.HeldBatch(s, 16, count=0)
    finally:
        s.close()


def _hand_overs(call, seconds: float) -> int:
    """How often a sleeping thread got the interpreter lock while this thread made `call()` back to back for
    `seconds`, with a switch interval (10 s) that never forces a hand-over: only a call that releases it does."""
    woken = [0]
    stop = threading.Event()

    def sleeper():
        while not stop.is_set():
            time.sleep(0.001)
            woken[0] += 1

    old = sys.getswitchinterval()
    t = threading.Thread(target=sleeper, daemon=True)
    t.start()
    time.sleep(0.05)  # the sleeper runs
    sys.setswitchinterval(10.0)
    try:
        w0 = woken[0]
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            call()
        return woken[0] - w0
    finally:
        sys.setswitchinterval(old)
        stop.set()
        t.join(timeout=2.0)


def test_a_held_call_never_hands_the_lock_to_a_waiting_thread_and_pythons_does():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        held = heldio.HeldSocket(b, 64)
        assert _hand_overs(held.recv, 0.05) <= 1  # at most the one turn already under way
        if heldio.batch_available():
            assert _hand_overs(heldio.HeldBatch(b, 64, socket.CMSG_SPACE(16)).recvmmsg_stamped, 0.05) <= 1
        assert _hand_overs(lambda: _py_recv(b), 0.3) >= 5  # Python's recv releases the lock each call
    finally:
        a.close()
        b.close()


def _py_recv(sock):
    try:
        return sock.recv(64, socket.MSG_DONTWAIT)
    except BlockingIOError:
        return None


def test_without_the_held_calls_the_same_contract_through_pythons_socket(monkeypatch):
    monkeypatch.setattr(heldio, "_CALLS", None)
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        recv, send = heldio.nonblocking(b, 64)
        assert recv() is None
        a.send(b"abc")
        assert recv() == b"abc"
        assert send(b"def") == 3 and a.recv(64) == b"def"
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("var, want", [("AMRD_HELD_IO", "False False"), ("AMRD_HELD_BATCH", "True False")])
def test_amrd_held_io_0_turns_them_off_and_amrd_held_batch_0_the_batch_alone(var, want):
    env = {**os.environ, var: "0"}
    out = subprocess.run([sys.executable, "-c",
                          "from amrd.io.can import heldio; print(heldio.available(), heldio.batch_available())"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.stdout.strip() == want, out.stderr


@pytest.mark.parametrize("kind", ["socketbus", "socketcan"])
@pytest.mark.parametrize("two", [False, True], ids=["one_bus", "two_buses"])
def test_the_links_ticks_hand_the_lock_over_only_without_the_held_calls(kind, two, monkeypatch):
    """Ticks' writes and reads through the CAN link (the robot's SocketCAN send / recvmsg on a stand-in socket, the
    HIL's cross-process bus; one bus and two): with the held calls no waiting thread gets the lock during the
    ticks, without them (Python's socket calls) it gets it at the frames. The other ends are drained with held
    calls in both arms, so only the link's own calls are counted."""
    import numpy as np
    from can.interfaces.socketcan import SocketcanBus

    import test_can_fasttx as tx  # the stand-in wires of the send path's tests
    from amrd.io.can import fastrx

    def raw(bus):
        return bus.socket if isinstance(bus, SocketcanBus) else None
    monkeypatch.setattr(tx.fasttx, "socketcan_socket", raw)
    monkeypatch.setattr(fastrx, "socketcan_socket", raw)
    real = heldio._CALLS
    counts = {}
    for held in (True, False):
        monkeypatch.setattr(heldio, "_CALLS", real if held else None)
        b = tx.robot(True, two)
        wire = tx.Wire(b, kind)
        monkeypatch.setattr(heldio, "_CALLS", real)
        peers = [heldio.HeldSocket(p, 256) for p in wire.peers]
        monkeypatch.setattr(heldio, "_CALLS", real if held else None)
        link = tx.CanLink(b, bus=wire.bus)
        link.open(0.0)
        cmd = tx.ActuatorCommand(np.zeros(b.n), np.zeros(b.n_w), np.zeros(b.n, bool), True)
        k = [0]

        def tick():
            k[0] += 1
            link.write(cmd, k[0], 0.001 * k[0])
            link.read(0.001 * k[0])
            for p in peers:
                for _ in range(100):
                    if p.recv() is None:
                        break
        try:
            tick()
            counts[held] = _hand_overs(tick, 0.1 if held else 0.3)
            assert link.read(0.001 * k[0]).counters["tx_frames"] > 100  # the ticks did send
        finally:
            link.close()
            for p in wire.peers:
                p.close()
    assert counts[True] <= 1 and counts[False] >= 5, counts
