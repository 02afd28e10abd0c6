"""Codec: round trips, errors, hypothesis properties, fast path == cantools + amr.dbc."""

import math

import can
import pytest
from hypothesis import given, settings, strategies as st

import firmware_protocol as fp
from firmware_protocol import codec

ALL_IDS = sorted(m.frame_id for m in fp.database().messages)

EXAMPLES = [
    fp.Command(1, 0.5, (1.25, -2.5), False, True, 0),
    fp.Command(15, -6.0, (60.0, -60.0), True, False, 255),
    fp.Sync(0), fp.Sync(65535),
    fp.Feedback(3, -math.pi, 6.5534, fp.PitchState.LIFTING, fp.Fault.ESTOP | fp.Fault.RANGE, 9),
    fp.Feedback(8, 0.0, -6.5536, fp.PitchState.GROUNDING, fp.ALL_FAULTS, 0),
    fp.WheelFeedback(2, (0.0, 3.0), (65.534, -65.536)),
    fp.Heartbeat(4, fp.NodeState.OPERATIONAL, 0, fp.PROTOCOL_VERSION, 2, 5, 1, 2, 3),
    fp.Heartbeat(5, fp.NodeState.ESTOP, 10, 1),
    fp.EStop(True), fp.EStop(False), fp.Reset(0), fp.Reset(7, fp.ResetAction.REBOOT),
]


def lsb(kind, signal):
    return fp.signal_scale(kind, signal)


def close(a, b, tol):
    return abs(a - b) <= tol * (1 + 1e-9)


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_every_message(msg):
    arb, data = fp.encode(msg)
    assert isinstance(data, bytes) and 0 <= arb <= 0x7FF
    assert (arb, data) == fp.encode_dbc(msg)
    back = fp.decode(arb, data)
    assert type(back) is type(msg)
    assert back == fp.decode_dbc(arb, data)
    assert fp.encode(back) == (arb, data)  # decode -> encode is the identity on the wire
    m = fp.to_can_message(msg)
    assert not m.is_extended_id and m.dlc == len(data)
    assert fp.from_can_message(m) == back


def test_round_trip_values():
    c = fp.decode(*fp.encode(fp.Command(3, 1.2345, (10.5, -59.99), True, True, 42)))
    assert c.node == 3 and c.lift and c.enable and c.counter == 42
    assert close(c.yaw_rate, 1.2345, lsb("Command", "YawRate"))
    assert close(c.wheel_rate[1], -59.99, lsb("Command", "WheelRate1"))
    w = fp.decode(*fp.encode(fp.WheelFeedback(1, (2 * math.pi + 0.1, -0.1), (0.0, 0.0))))
    assert close(w.wheel_angle[0], 0.1, 1e-4) and close(w.wheel_angle[1], 2 * math.pi - 0.1, 1e-4)
    assert fp.decode(*fp.encode(fp.WheelFeedback(1, (2 * math.pi - 1e-9, 0.0), (0, 0)))).wheel_angle[0] == 0.0


def test_ids_priority_and_node_bits():
    assert fp.ESTOP_ID < fp.SYNC_ID < fp.COMMAND_BASE < fp.FEEDBACK_BASE < fp.HEARTBEAT_BASE
    assert fp.FEEDBACK_BASE < fp.WHEEL_FEEDBACK_BASE < fp.RESET_BASE < fp.HEARTBEAT_BASE
    for node in range(1, fp.MAX_NODES + 1):
        for kind, base in (("Command", fp.COMMAND_BASE), ("Feedback", fp.FEEDBACK_BASE),
                           ("WheelFeedback", fp.WHEEL_FEEDBACK_BASE), ("Heartbeat", fp.HEARTBEAT_BASE),
                           ("Reset", fp.RESET_BASE)):
            assert fp.frame_id(kind, node) == base | node
            assert fp.frame_kind(base | node) == (kind, node)
    assert fp.frame_id("Reset", 0) == fp.RESET_BASE
    assert fp.PROTOCOL_VERSION == 1 and fp.MAX_NODES == 15


def test_requirements_resolution_and_range():
    lo, hi = fp.signal_range("Command", "YawRate")
    assert lo <= -3 and hi >= 3 and lsb("Command", "YawRate") <= 0.001
    lo, hi = fp.signal_range("Command", "WheelRate0")
    assert lo <= -60 and hi >= 60 and lsb("Command", "WheelRate0") <= 0.01
    lo, hi = fp.signal_range("Feedback", "Yaw")
    assert lo <= -math.pi and hi >= math.pi and lsb("Feedback", "Yaw") <= 0.0005


@pytest.mark.parametrize("bad", [
    fp.Command(1, math.nan, (0, 0), False, True, 0),
    fp.Command(1, 0.0, (math.inf, 0), False, True, 0),
    fp.Command(1, 6.01, (0, 0), False, True, 0),
    fp.Command(1, 0.0, (0, -60.1), False, True, 0),
    fp.Command(1, 0.0, (0, 0), False, True, 256),
    fp.Command(1, 0.0, (0, 0), False, True, 1.5),
    fp.Command(1, 0.0, (0, 0, 0), False, True, 1),
    fp.Command(1, "x", (0, 0), False, True, 1),
    fp.Command(0, 0.0, (0, 0), False, True, 0),
    fp.Command(16, 0.0, (0, 0), False, True, 0),
    fp.Sync(65536), fp.Sync(-1),
    fp.Feedback(1, 3.2, 0.0, fp.PitchState.GROUNDED, 0, 0),
    fp.Feedback(1, 0.0, 0.0, fp.PitchState.GROUNDED, 1 << 15, 0),
    fp.Feedback(1, 0.0, 0.0, 4, 0, 0),
    fp.WheelFeedback(1, (math.nan, 0), (0, 0)),
    fp.WheelFeedback(1, (0, 0), (70, 0)),
    fp.Heartbeat(1, 5, 0, 1),
    fp.Heartbeat(1, fp.NodeState.BOOT, 0, 1, n_wheels=3),
    fp.Reset(16), fp.Reset(1, 3), fp.EStop(2),
    "not a message",
])
def test_encode_rejects(bad):
    with pytest.raises(fp.ProtocolError):
        fp.encode(bad)


def test_decode_errors_say_what_and_where():
    with pytest.raises(fp.ProtocolError, match="unknown arbitration id 0x123") as e:
        fp.decode(0x123, bytes(8))
    assert e.value.kind == "unknown_id"
    with pytest.raises(fp.ProtocolError, match=r"Command_2 \(0x102\): length 7, expected 8") as e:
        fp.decode(0x102, bytes(7))
    assert e.value.kind == "length" and e.value.message == "Command_2"
    raw = (31000).to_bytes(2, "little", signed=True) + bytes(6)  # 6.2 rad/s > 6
    with pytest.raises(fp.ProtocolError, match="YawRate") as e:
        fp.decode(0x103, raw)
    assert e.value.kind == "range" and e.value.signal == "YawRate" and e.value.arbitration_id == 0x103
    with pytest.raises(fp.ProtocolError, match="State"):
        fp.decode(0x701, bytes([9]) + bytes(7))
    with pytest.raises(fp.ProtocolError):
        fp.decode(0x600, bytes([0]))  # Reset action 0 is not defined
    for arb, data in [(None, b""), ("0x10", b"\0\0"), (0x10, None), (0x10, "ab"), (0x10, 5),
                      (True, b"\0\0"), (-1, b""), (1 << 40, b"")]:
        with pytest.raises(fp.ProtocolError):
            fp.decode(arb, data)


def test_reserved_bits_ignored():
    arb, data = fp.encode(fp.Command(1, 0.1, (0, 0), True, True, 5))
    data2 = bytearray(data)
    data2[6] |= 0xFC
    assert fp.decode(arb, bytes(data2)) == fp.decode(arb, data)


def test_from_can_message_rejects_non_protocol_frames():
    for kw in (dict(is_extended_id=True), dict(is_remote_frame=True), dict(is_error_frame=True),
               dict(is_fd=True)):
        with pytest.raises(fp.ProtocolError):
            fp.from_can_message(can.Message(arbitration_id=0x10, data=b"\0\0", **{"is_extended_id": False, **kw}))
    with pytest.raises(fp.ProtocolError):
        fp.from_can_message("nope")


# ------------------------------------------------------------------ hypothesis properties

# most draws are an unknown id or a wrong length (one check each); every id's right-length payloads are the next test's
@settings(max_examples=500, deadline=None)
@given(st.integers(min_value=-10, max_value=0x900), st.binary(min_size=0, max_size=9))
def test_random_frames_raise_only_protocol_error(arb, data):
    try:
        msg = fp.decode(arb, data)
    except fp.ProtocolError:
        return
    assert fp.encode(msg)[0] == arb


@settings(max_examples=800, deadline=None)  # each of the 78 ids ~10 times: a wrong bit, sign or scale shows at once
@given(st.sampled_from(ALL_IDS), st.data())
def test_random_payloads_at_every_id(arb, data):
    length = fp.database().get_message_by_frame_id(arb).length
    payload = data.draw(st.binary(min_size=length, max_size=length))
    try:
        msg = fp.decode(arb, payload)
    except fp.ProtocolError:
        with pytest.raises(fp.ProtocolError):
            fp.decode_dbc(arb, payload)
        return
    # fast path == cantools + DBC, both directions, for every message of the DBC
    assert msg == fp.decode_dbc(arb, payload)
    assert fp.encode(msg) == fp.encode_dbc(msg)
    # and re-encoding gives the payload back, reserved bits aside
    used = 0
    for s in fp.database().get_message_by_frame_id(arb).signals:
        used |= ((1 << s.length) - 1) << s.start
    assert fp.encode(msg)[1] == (int.from_bytes(payload, "little") & used).to_bytes(length, "little")


yaw_rates = st.floats(min_value=-6.0, max_value=6.0)
wheel_rates = st.floats(min_value=-60.0, max_value=60.0)
nodes = st.integers(min_value=1, max_value=fp.MAX_NODES)
u8 = st.integers(min_value=0, max_value=255)
commands = st.builds(fp.Command, nodes, yaw_rates, st.tuples(wheel_rates, wheel_rates),
                     st.booleans(), st.booleans(), u8)


@settings(max_examples=400, deadline=None)  # the floats' draws include the range ends, zero and both signs
@given(commands)
def test_random_valid_commands_round_trip_within_one_lsb(cmd):
    arb, data = fp.encode(cmd)
    assert (arb, data) == fp.encode_dbc(cmd)
    back = fp.decode(arb, data)
    assert (back.node, back.lift, back.enable, back.counter) == (cmd.node, cmd.lift, cmd.enable, cmd.counter)
    assert close(back.yaw_rate, cmd.yaw_rate, lsb("Command", "YawRate"))
    for a, b in zip(back.wheel_rate, cmd.wheel_rate):
        assert close(a, b, lsb("Command", "WheelRate0"))


@settings(max_examples=300, deadline=None)
@given(st.builds(fp.Feedback, nodes, st.floats(min_value=-3.1416, max_value=3.1416),
                 st.floats(min_value=-6.5536, max_value=6.5534), st.sampled_from(list(fp.PitchState)),
                 st.integers(min_value=0, max_value=int(fp.ALL_FAULTS)).map(lambda f: fp.Fault(f & int(fp.ALL_FAULTS))), u8),
       st.builds(fp.WheelFeedback, nodes,
                 st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
                 st.tuples(st.floats(-65.536, 65.534), st.floats(-65.536, 65.534))))
def test_random_feedback_round_trip(fb, wf):
    arb, data = fp.encode(fb)
    assert (arb, data) == fp.encode_dbc(fb)
    back = fp.decode(arb, data)
    assert (back.pitch, back.faults, back.counter) == (fb.pitch, fb.faults, fb.counter)
    assert close(back.yaw, fb.yaw, lsb("Feedback", "Yaw"))
    assert close(back.yaw_rate, fb.yaw_rate, lsb("Feedback", "YawRate"))
    arb, data = fp.encode(wf)
    assert (arb, data) == fp.encode_dbc(wf)
    back = fp.decode(arb, data)
    for a, b in zip(back.wheel_angle, wf.wheel_angle):
        d = math.remainder(a - b, 2 * math.pi)
        assert abs(d) <= lsb("WheelFeedback", "WheelAngle0") + 1e-9
        assert 0.0 <= a < 2 * math.pi


@settings(max_examples=500, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True))
def test_out_of_range_or_nan_commands_raise(y, w):
    cmd = fp.Command(1, y, (w, 0.0), False, True, 0)
    valid = -6.0 <= y <= 6.0 and -60.0 <= w <= 60.0
    if valid:
        assert fp.encode(cmd) == fp.encode_dbc(cmd)
    else:
        with pytest.raises(fp.ProtocolError):
            fp.encode(cmd)


def test_fast_path_is_faster_than_cantools():
    import timeit
    cmd = fp.Command(3, 1.0, (2.0, 3.0), True, True, 1)
    arb, data = fp.encode(cmd)
    fast = min(timeit.repeat(lambda: fp.encode(cmd), number=300, repeat=5))
    slow = min(timeit.repeat(lambda: codec.database().get_message_by_frame_id(arb).encode(
        {"YawRate": 1.0, "WheelRate0": 2.0, "WheelRate1": 3.0, "Enable": 1, "Lift": 1, "Counter": 1}),
        number=300, repeat=5))
    assert fast < slow


def test_decoders_leave_out_only_range_checks_that_cannot_fail():
    """A signal's decode range check is left out (firmware_protocol.layout.range_always_holds) only when
    every raw value decodes inside the range: checked value by value for every signal layout of both DBCs
    (up to 16 bits; wider ones at their extremes and around zero), and the checks that stay can fail."""
    from firmware_protocol import codec_fd
    from firmware_protocol.layout import range_always_holds

    seen = {}
    for mod in (codec, codec_fd):
        for lay in mod._BY_ID.values():
            for s in lay.sigs:
                seen[(s.length, s.signed, s.scale, s.offset, s.minimum, s.maximum, s.identity)] = s
    dropped = kept = 0
    for s in seen.values():
        r_lo, r_hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.signed else (0, s.mask)
        raws = range(r_lo, r_hi + 1) if s.length <= 16 else [r_lo, r_lo + 1, -1, 0, 1, r_hi - 1, r_hi]
        lo, hi = s.minimum - s.tol, s.maximum + s.tol
        inside = all(lo <= (r if s.identity else r * s.scale + s.offset) <= hi for r in raws)
        if range_always_holds(s):
            dropped += 1
            assert inside, s
        else:
            kept += 1
            assert not inside or s.length > 16, s  # a check that stays has a raw value outside the range
    assert dropped and kept
