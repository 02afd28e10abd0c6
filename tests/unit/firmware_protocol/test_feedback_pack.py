"""The node's generated Feedback packer gives the bytes of the codecs' encode, both protocols, over random readings;
and a node's feedback_frames are what it sent before the packer (the codec's frames of its checked readings)."""

import math

from hypothesis import given, settings, strategies as st

import firmware_protocol as fp
from firmware_protocol.feedback_pack import feedback_packer

P1, P2 = fp.protocol(1), fp.protocol(2)


def in_range(proto, kind, signal):
    lo, hi = proto.signal_range(kind, signal)
    return st.one_of(st.floats(lo, hi, allow_nan=False), st.sampled_from([lo, hi, 0.0, -0.0]))


angles = st.one_of(st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False),
                   st.sampled_from([0.0, -0.0, 2.0 * math.pi, -2.0 * math.pi, math.pi, 2.0 * math.pi - 1e-12, -1e-300]))
faults = st.integers(0, int(fp.ALL_FAULTS)).map(lambda f: fp.Fault(f & int(fp.ALL_FAULTS)))
pitches = st.sampled_from(list(fp.PitchState))


def reference(proto, nid, nw, y, yr, p, f, c, wa, wr):
    """The frames the node sent before the packer: the codec's encode of the messages."""
    if proto is P2:
        return [P2.encode(fp.FeedbackFD(nid, y, yr, p, f, c, wa, wr))]
    out = [P1.encode(fp.Feedback(nid, y, yr, p, f, c))]
    return out + ([P1.encode(fp.WheelFeedback(nid, wa, wr))] if nw else [])


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([1, 2]), st.data())
def test_the_packer_gives_the_codecs_bytes(version, data):
    proto = fp.protocol(version)
    nid = data.draw(st.integers(1, proto.MAX_NODES), "node")
    nw = data.draw(st.integers(0, 2), "wheels")
    wkind = "Feedback" if version == 2 else "WheelFeedback"
    y = data.draw(in_range(proto, "Feedback", "Yaw"), "yaw")
    yr = data.draw(in_range(proto, "Feedback", "YawRate"), "yaw_rate")
    wa = (data.draw(angles, "wa0"), data.draw(angles, "wa1"))
    wr = (data.draw(in_range(proto, wkind, "WheelRate0")), data.draw(in_range(proto, wkind, "WheelRate1")))
    p, f, c = data.draw(pitches), data.draw(faults), data.draw(st.integers(0, 255))
    got = feedback_packer(proto, nid, nw)(y, yr, p, f, c, wa[0], wa[1], wr[0], wr[1])
    assert got == reference(proto, nid, nw, y, yr, p, f, c, wa, wr)


def test_every_fault_bit_lands_where_the_codec_puts_it():
    for proto in (P1, P2):
        pack = feedback_packer(proto, 3, 2)
        for f in [fp.Fault(0), fp.ALL_FAULTS] + [fp.Fault(b) for b in fp.FAULT_SIGNALS]:
            got = pack(0.0, 0.0, fp.PitchState.GROUNDED, f, 0, 0.0, 0.0, 0.0, 0.0)
            assert got == reference(proto, 3, 2, 0.0, 0.0, fp.PitchState.GROUNDED, f, 0, (0.0, 0.0), (0.0, 0.0))


@settings(max_examples=150, deadline=None)
@given(st.sampled_from([1, 2]), st.integers(0, 2), st.lists(st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10)), min_size=6, max_size=6), pitches)
def test_a_nodes_feedback_is_the_codecs_frames_of_its_checked_readings(version, nw, v, pitch):
    """Readings out of range saturate, non-finite ones send 0 and latch ENCODER (then a Heartbeat follows): the
    frames are the codec's encode of the readings as the node checked them."""
    proto = fp.protocol(version)
    node = fp.NodeStateMachine(2, nw, protocol=version)
    node.handle(*(proto.encode(fp.Sync(0)) if version == 1 else proto.encode_tick(0, {})[-1]), now=0.0)
    assert node.state is fp.NodeState.PRE_OPERATIONAL
    out = node.feedback_frames(v[0], v[1], (v[2], v[3]), (v[4], v[5]), pitch)

    wkind = "Feedback" if version == 2 else "WheelFeedback"

    def checked(x, kind, sig, clamp=True):
        x = float(x)
        if not math.isfinite(x):
            return 0.0, False
        lo, hi = proto.signal_range(kind, sig) if kind else (-math.inf, math.inf)
        return min(max(x, lo), hi), clamp or lo <= x <= hi

    y, ok0 = checked(v[0], "Feedback", "Yaw", clamp=False)
    yr, ok1 = checked(v[1], "Feedback", "YawRate")
    wa, wr, ok = [0.0, 0.0], [0.0, 0.0], ok0 and ok1
    for i in range(nw):
        wa[i], g = checked(v[2 + i], None, None)
        wr[i], h = checked(v[4 + i], wkind, f"WheelRate{i}")
        ok = ok and g and h
    faults = fp.Fault(0) if ok else fp.Fault.ENCODER
    ref = reference(proto, 2, nw, y, yr, pitch, faults, 0, tuple(wa), tuple(wr))
    assert out[:len(ref)] == ref
    assert (node.state is fp.NodeState.FAULT) == (not ok)
    assert len(out) == len(ref) + (0 if ok else 1)  # the Heartbeat of the state change


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([1, 2]), st.data())
def test_the_packers_words_are_the_frames_integer(version, data):
    """The fast path (the frame's fields packed as little-endian words by struct) against the general one (the
    frame's one integer): the same bytes, random readings, every node and wheel count, both protocols."""
    proto = fp.protocol(version)
    nid = data.draw(st.integers(1, proto.MAX_NODES), "node")
    nw = data.draw(st.integers(0, 2), "wheels")
    wkind = "Feedback" if version == 2 else "WheelFeedback"
    args = (data.draw(in_range(proto, "Feedback", "Yaw")), data.draw(in_range(proto, "Feedback", "YawRate")),
            data.draw(pitches), data.draw(faults), data.draw(st.integers(0, 255)), data.draw(angles),
            data.draw(angles), data.draw(in_range(proto, wkind, "WheelRate0")),
            data.draw(in_range(proto, wkind, "WheelRate1")))
    fast, general = feedback_packer(proto, nid, nw), feedback_packer(proto, nid, nw, words=False)
    assert fast(*args) == general(*args)
    assert fast.__code__.co_names != general.__code__.co_names  # the fast one packs words (struct), the other not
