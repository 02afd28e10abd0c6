"""The receive hot path keeps the protocol's meaning: random frame sequences (valid node frames, raw payloads
in and out of range, short and long frames, unknown and other nodes' ids, host frames, error, remote,
extended and FD frames) give the same reading, faults, events, counters and node rows whether the drain
takes this build's node frames through its hot path (lean decoders, state updated in place) or every frame
through the general path (firmware_protocol.from_can_message, as it does while a trace is written); and the
lean decoders decode every payload as the protocol's own decoder does."""
from __future__ import annotations

import collections
import os
import tempfile
import time

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from amrd.io.can.fastrx import RxFrame
from amrd.io.can.link import CanLink
from amrd.io.can.rxcodec import COUNTER
from amrd.io.can.tables import FEEDBACK, FEEDBACK_WHEELS, HEARTBEAT, WHEELS, FastTables
from amrd.testing.lockstep import standin_build as make_build


class ListBus(can.BusABC):
    """Frames handed in by the test; `recv_nowait` (the link's fast reader) and recv give them in order."""

    def __init__(self):
        self.q = collections.deque()
        super().__init__(channel="list")

    def _recv_internal(self, timeout):
        return (self.q.popleft() if self.q else None), False

    def recv_nowait(self):
        return self.q.popleft() if self.q else None

    def send(self, msg, timeout=None):
        pass


def _builds():
    return {False: make_build("dual-n8"), True: make_build("dual-n8", can={"fd": True, "data_bitrate": 8_000_000})}


BUILDS = _builds()


def _frames(fd: bool):
    """A strategy of one received frame as (arbitration id, data, flags) with flags a dict of can.Message fields."""
    p = fp.protocol(2 if fd else 1)
    nodes = list(BUILDS[fd].node_ids)
    kinds = ["Feedback", "Heartbeat"] + ([] if fd else ["WheelFeedback"])

    yaw = st.floats(-3.2, 3.2, allow_nan=False)
    rate = st.floats(-6.0, 6.0, allow_nan=False)
    faults = st.integers(0, int(fp.ALL_FAULTS)).map(fp.Fault)
    pitch = st.sampled_from(list(fp.PitchState))
    wheel = st.tuples(st.floats(-10.0, 10.0, allow_nan=False), st.floats(-10.0, 10.0, allow_nan=False))

    def encoded(msg):
        try:
            arb, data = p.encode(msg)
        except fp.ProtocolError:
            return None
        return arb, bytes(data), {}

    others = [k for k in range(1, p.MAX_NODES + 1) if k not in nodes][:1]  # another robot's node
    node = st.sampled_from(nodes + others)
    counter = st.one_of(st.integers(0, 5), st.integers(0, 255))  # mostly the Syncs of the run (numbers 0..3)
    if fd:
        fb = st.builds(lambda n, y, r, pt, f, c, wa, wr: encoded(fp.FeedbackFD(n, y, r, pt, f, c, wa, wr)),
                       node, yaw, rate, pitch, faults, counter, wheel, wheel)
    else:
        fb = st.builds(lambda n, y, r, pt, f, c: encoded(fp.Feedback(n, y, r, pt, f, c)),
                       node, yaw, rate, pitch, faults, counter)
    hb = st.builds(lambda n, s, e, v: encoded(fp.Heartbeat(n, s, e, v)), node, st.sampled_from(list(fp.NodeState)),
                   st.integers(0, 255), st.sampled_from([p.PROTOCOL_VERSION, p.PROTOCOL_VERSION, 1, 2, 7]))
    valid = [fb, hb]
    if not fd:
        valid.append(st.builds(lambda n, wa, wr: encoded(fp.WheelFeedback(n, wa, wr)), node, wheel, wheel))

    def length_of(kind):
        return p.fast_decoder(p.frame_id(kind, nodes[0]))[2]

    raw = st.builds(lambda kind, nid, payload: (p.frame_id(kind, nid), payload, {}),
                    st.sampled_from(kinds), st.sampled_from(nodes),
                    st.sampled_from(kinds).flatmap(lambda k: st.binary(min_size=length_of(k), max_size=length_of(k))))
    odd_length = st.builds(lambda kind, nid, payload: (p.frame_id(kind, nid), payload, {}),
                           st.sampled_from(kinds), st.sampled_from(nodes), st.binary(min_size=0, max_size=8))
    unknown = st.builds(lambda arb, payload: (arb, payload, {}), st.integers(0, 0x7FF), st.binary(max_size=8))
    flagged = st.builds(lambda kind, nid, payload, fl: (p.frame_id(kind, nid), payload, fl),
                        st.sampled_from(kinds), st.sampled_from(nodes), st.binary(min_size=8, max_size=8),
                        st.sampled_from([{"is_remote_frame": True}, {"is_extended_id": True},
                                         {"is_fd": not fd, "bitrate_switch": not fd}]))
    error = st.builds(lambda cls, payload: (cls, payload, {"is_error_frame": True}),
                      st.sampled_from([0x004, 0x040, 0x100, 0x080, 0x020]),
                      st.sampled_from([bytes(8), bytes([0, 0x10]) + bytes(6), bytes([0, 0x40]) + bytes(6)]))
    host = st.builds(lambda t: encoded(fp.Sync(t)) if not fd else None, st.integers(0, 255))
    return st.one_of(*valid, *valid, raw, odd_length, unknown, flagged, error, host).filter(lambda f: f is not None)


def _message(arb, data, flags, ts, fd):
    # named by the link's channel (a trace renames a frame's channel to it)
    kw = dict(arbitration_id=arb, data=data, is_extended_id=False, timestamp=ts, is_rx=True,
              channel=BUILDS[fd].can.channel)
    if fd:
        kw.update(is_fd=True, bitrate_switch=True)
    kw.update(flags)
    m = can.Message(**kw)
    m.dlc = len(data)  # a short or long payload as it came (python-can would pad an FD one)
    return m


def _as_fast_reader_gives(m, plain_as_rxframe: bool):
    """What a fast reader (amrd.io.can.fastrx) returns: an RxFrame for a standard-id data frame, else the Message."""
    if plain_as_rxframe and not (m.is_error_frame or m.is_remote_frame or m.is_extended_id):
        return RxFrame(m.timestamp, m.arbitration_id, m.dlc, bytes(m.data), m.channel, m.is_fd, m.bitrate_switch)
    return m


def _values(a) -> list:
    """An array's values, NaN as None (NaN equals nothing, not even itself)."""
    return [None if x != x else x for x in np.asarray(a, dtype=float).tolist()]


def _state(link, r, now):
    rx = link.rx
    return dict(phi=_values(r.phi), phi_dot=_values(r.phi_dot), rho=_values(r.rho), rho_dot=_values(r.rho_dot),
                pitch=r.pitch, node_state=r.node_state, faults=r.faults, events=r.events,
                counters={k: v for k, v in r.counters.items() if k not in ("tx_frames",)},
                age=_values(r.feedback_age), nodes=link.node_table(now), bad=list(rx.node_bad),
                node_faults=[int(f) for f in rx.node_faults], answered=list(link.ledger.answered),
                off=sorted(map(str, rx.off)), passive=sorted(map(str, rx.passive)), behind=rx.rx_behind)


def _links(fd, tmp):
    b = BUILDS[fd]
    hot_bus, ref_bus = ListBus(), ListBus()
    hot = CanLink(b, bus=hot_bus)
    ref = CanLink(b, bus=ref_bus, trace=os.path.join(tmp, "ref.log"))  # a trace: every frame on the general path
    return (hot, hot_bus), (ref, ref_bus)


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_hot_path_and_general_path_agree_on_random_frame_sequences(fd):
    frame = _frames(fd)

    @settings(max_examples=20, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
    @given(ticks=st.lists(st.tuples(st.lists(frame, max_size=16), st.booleans(), st.booleans()), min_size=1, max_size=4))
    def check(ticks):
        with tempfile.TemporaryDirectory() as tmp:
            (hot, hbus), (ref, rbus) = _links(fd, tmp)
            wall0 = time.time()
            now = 100.0
            hot.open(now)
            ref.open(now)
            try:
                for k, (frames, as_rx, early) in enumerate(ticks):
                    now += 0.01
                    wall = time.time()
                    for link in (hot, ref):
                        link.ledger.sent(wall - 0.004, k)  # the Commands of number k: counter k
                    for j, (arb, data, flags) in enumerate(frames):
                        # most frames after the Sync; `early`: the first before it (answers an older Sync)
                        ts = wall - (0.006 if early and j == 0 else 0.001) + 1e-6 * j
                        hbus.q.append(_as_fast_reader_gives(_message(arb, data, flags, ts, fd), as_rx))
                        rbus.q.append(_message(arb, data, flags, ts, fd))
                    a, b = hot.read(now), ref.read(now)
                    assert not hbus.q and not rbus.q
                    sa, sb = _state(hot, a, now), _state(ref, b, now)
                    assert sa == sb, {key: (sa[key], sb[key]) for key in sa if sa[key] != sb[key]}
                assert wall0 <= time.time()
            finally:
                for link, bus in ((hot, hbus), (ref, rbus)):
                    link.close()
                    bus.shutdown()

    check()


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_lean_decoders_decode_every_payload_as_the_protocol(fd):
    """Each hot-path decoder of the build against firmware_protocol's decode of random payloads: the same
    values (or both out of range)."""
    b = BUILDS[fd]
    p = fp.protocol(2 if fd else 1)
    link = CanLink(b, bus=None)
    t = FastTables(p, fd, link.node_ids, link.wheel_slots, b.n)
    rng = np.random.default_rng(7)
    for fid, (kind, i, length, dec, extra) in t.rx.items():
        for payload in [bytes(length), b"\xff" * length] + [rng.bytes(length) for _ in range(200)]:
            try:
                msg = p.decode(fid, payload)
            except fp.ProtocolError:
                assert dec(payload) is None, (hex(fid), payload.hex())
                continue
            v = dec(payload)
            assert v is not None, (hex(fid), payload.hex())
            if kind == HEARTBEAT:
                assert v[extra[0]] == int(msg.state) and v[extra[1]] == int(msg.error_code)
                assert v[extra[2]] == msg.protocol_version
                continue
            if kind in (FEEDBACK, FEEDBACK_WHEELS):
                faults = 0
                for k, bit in extra[0]:
                    faults |= ((v[3] >> k) & 1) << bit
                assert (v[0], v[1], v[2], faults) == (msg.yaw, msg.yaw_rate, int(msg.pitch), int(msg.faults))
                assert v[COUNTER] == msg.counter and type(v[COUNTER]) is int
            if kind in (WHEELS, FEEDBACK_WHEELS):
                o = extra[1]
                assert (v[o], v[o + 1]) == tuple(msg.wheel_angle) and (v[o + 2], v[o + 3]) == tuple(msg.wheel_rate)
