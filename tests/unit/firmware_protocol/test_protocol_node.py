"""Reference node state machine: boot, enable, timeout, e-stop latch and reset, counters, faults."""

import math

from hypothesis import given, settings, strategies as st

import firmware_protocol as fp
from firmware_protocol import NodeState as S


class Bus:
    """Drives one node like the host would."""

    def __init__(self, node_id=2, n_wheels=2, **kw):
        self.node = fp.NodeStateMachine(node_id, n_wheels, **kw)
        self.id = node_id
        self.tick = 0
        self.counter = 0
        self.out = []

    def send(self, msg):
        self.out += self.node.handle(*fp.encode(msg))

    def cmd(self, yaw=0.5, wheels=(1.0, -1.0), lift=False, enable=True, counter=None):
        if counter is None:
            counter = self.counter
            self.counter = (self.counter + 1) & 0xFF
        self.send(fp.Command(self.id, yaw, wheels, lift, enable, counter))

    def sync(self, now=None):
        self.tick = (self.tick + 1) & 0xFFFF
        self.out += self.node.handle(*fp.encode(fp.Sync(self.tick)), now=now)

    def heartbeats(self):
        return [fp.decode(*f) for f in self.out if fp.frame_kind(f[0])[0] == "Heartbeat"]


def operational(**kw):
    b = Bus(**kw)
    b.sync()
    assert b.node.state is S.PRE_OPERATIONAL
    b.cmd()
    assert b.node.state is S.PRE_OPERATIONAL and not b.node.actuators.enabled  # not before SYNC
    b.sync()
    assert b.node.state is S.OPERATIONAL
    return b


def test_boot_to_pre_operational_to_operational_and_back():
    b = Bus()
    assert b.node.state is S.BOOT
    assert fp.decode(*b.node.heartbeat_frame()).state is S.BOOT
    b.cmd()  # ignored in BOOT
    assert b.node.feedback_frames(0, 0) == []
    b.sync()
    assert b.node.state is S.PRE_OPERATIONAL
    assert b.node.actuators == fp.Actuators()
    b.cmd(yaw=0.7, wheels=(2.0, 3.0), lift=True)
    assert b.node.actuators == fp.Actuators()  # takes effect at the next SYNC only
    b.sync()
    assert b.node.state is S.OPERATIONAL
    a = b.node.actuators
    assert math.isclose(a.yaw_rate, 0.7, abs_tol=2e-4) and a.wheel_rate == (2.0, 3.0)
    assert a.lift and a.enabled
    b.cmd(enable=False)
    assert b.node.state is S.OPERATIONAL
    b.sync()
    assert b.node.state is S.PRE_OPERATIONAL and b.node.actuators == fp.Actuators()
    states = [h.state for h in b.heartbeats()]
    assert states == [S.PRE_OPERATIONAL, S.OPERATIONAL, S.PRE_OPERATIONAL]
    hb = fp.decode(*b.node.heartbeat_frame())
    assert (hb.protocol_version, hb.n_wheels, hb.timeout_ticks) == (fp.PROTOCOL_VERSION, 2, 5)


def test_commands_apply_at_sync_latest_wins():
    b = operational()
    b.cmd(yaw=0.1)
    b.cmd(yaw=0.2)
    assert b.node.actuators.yaw_rate == 0.5
    b.sync()
    assert math.isclose(b.node.actuators.yaw_rate, 0.2, abs_tol=2e-4)


def test_command_timeout_stops_grounds_and_latches():
    b = operational(timeout_ticks=3)
    b.cmd(lift=True)
    b.sync()
    assert b.node.actuators.lift
    b.sync()
    b.sync()
    assert b.node.state is S.OPERATIONAL and b.node.actuators.lift  # held for timeout_ticks - 1
    b.sync()
    assert b.node.state is S.FAULT
    assert b.node.actuators == fp.Actuators()
    assert b.node.faults & fp.Fault.COMMAND_TIMEOUT
    assert b.node.error_code == fp.ErrorCode.COMMAND_TIMEOUT
    fb = fp.decode(*b.node.feedback_frames(0.0, 0.0, (0, 0), (0, 0), fp.PitchState.GROUNDED)[0])
    assert fb.faults & fp.Fault.COMMAND_TIMEOUT
    # commands do not revive it; Reset, then an enable edge, does
    b.cmd(); b.sync()
    assert b.node.state is S.FAULT
    b.send(fp.Reset(b.id))
    assert b.node.state is S.PRE_OPERATIONAL and b.node.faults == fp.Fault.NONE
    b.cmd(); b.sync()
    assert b.node.state is S.PRE_OPERATIONAL  # enable edge required after a fault
    assert b.node.error_code == fp.ErrorCode.ENABLE_EDGE_REQUIRED
    b.cmd(enable=False); b.sync()
    b.cmd(); b.sync()
    assert b.node.state is S.OPERATIONAL


def test_no_timeout_when_commands_keep_coming_and_none_in_pre_operational():
    b = operational(timeout_ticks=2)
    for _ in range(50):
        b.cmd(); b.sync()
    assert b.node.state is S.OPERATIONAL and b.node.faults == fp.Fault.NONE
    b.cmd(enable=False); b.sync()
    for _ in range(10):
        b.sync()
    assert b.node.state is S.PRE_OPERATIONAL


def test_sync_timeout_by_local_clock():
    b = Bus(sync_timeout=0.05)
    b.sync(now=0.0); b.cmd(); b.sync(now=0.01)
    assert b.node.state is S.OPERATIONAL
    assert b.node.poll(0.05) == []
    out = b.node.poll(0.07)
    assert b.node.state is S.FAULT and fp.decode(*out[0]).error_code == fp.ErrorCode.SYNC_TIMEOUT
    assert b.node.actuators == fp.Actuators()


def test_estop_latched_until_release_and_reset():
    b = operational()
    b.send(fp.EStop(True))
    assert b.node.state is S.ESTOP and b.node.actuators == fp.Actuators()  # immediate, no SYNC
    assert b.node.faults & fp.Fault.ESTOP
    b.send(fp.EStop(False))
    b.cmd(); b.sync()
    assert b.node.state is S.ESTOP  # latched
    b.send(fp.EStop(True))
    b.send(fp.Reset(0))
    assert b.node.state is S.ESTOP and b.node.error_code == fp.ErrorCode.RESET_REFUSED
    b.send(fp.EStop(False))
    b.send(fp.Reset(0))
    assert b.node.state is S.PRE_OPERATIONAL and b.node.faults == fp.Fault.NONE
    b.cmd(enable=False); b.sync(); b.cmd(); b.sync()
    assert b.node.state is S.OPERATIONAL
    assert S.ESTOP in [h.state for h in b.heartbeats()]


def test_garbled_estop_is_an_estop():
    b = operational()
    b.node.handle(fp.ESTOP_ID, b"\x00\x00")  # wrong DLC
    assert b.node.state is S.ESTOP and b.node.faults & fp.Fault.BAD_FRAME


def test_estop_from_any_state_and_reset_of_other_node_ignored():
    for prep in (lambda b: None, lambda b: b.sync()):
        b = Bus()
        prep(b)
        b.send(fp.EStop(True))
        assert b.node.state is S.ESTOP
        b.send(fp.EStop(False))
        b.send(fp.Reset(b.id + 1))
        assert b.node.state is S.ESTOP


def test_counter_gap_counted_and_reported_repeat_rejected():
    b = operational()
    b.cmd(counter=5)  # last was 0: gap of 4
    assert b.node.faults & fp.Fault.COUNTER_GAP
    assert b.node.stats.gaps == 4 and b.node.error_code == fp.ErrorCode.COUNTER_GAP
    b.sync()
    assert b.node.state is S.OPERATIONAL and b.node.applied_counter == 5  # newest still applied
    b.cmd(counter=5, yaw=1.0)  # repeat
    b.sync()
    assert b.node.stats.rejected == 1 and b.node.error_code == fp.ErrorCode.COUNTER_REPEAT
    assert b.node.actuators.yaw_rate == 0.5
    b.cmd(counter=6); b.cmd(counter=7)
    hb = fp.decode(*b.node.heartbeat_frame())
    assert (hb.gap_count, hb.reject_count) == (4, 1)
    fb = fp.decode(*b.node.feedback_frames(0, 0, (0, 0), (0, 0), fp.PitchState.GROUNDED)[0])
    assert fb.faults & fp.Fault.COUNTER_GAP and fb.counter == 5
    b.send(fp.Reset(b.id))  # clears warnings, keeps running
    assert b.node.state is S.OPERATIONAL and b.node.faults == fp.Fault.NONE


def test_counter_wraps_without_gap():
    b = operational()
    b.counter = 1
    for _ in range(600):
        b.cmd(); b.sync()
    assert b.node.stats.gaps == 0 and b.node.faults == fp.Fault.NONE


def test_out_of_range_commands_rejected_not_applied():
    b = operational()
    raw = bytearray(fp.encode(fp.Command(b.id, 0.0, (0.0, 0.0), True, True, b.counter))[1])
    raw[0:2] = (31000).to_bytes(2, "little", signed=True)  # 6.2 rad/s
    b.counter += 1
    b.node.handle(fp.frame_id("Command", b.id), bytes(raw))
    b.sync()
    assert b.node.actuators.yaw_rate == 0.5 and not b.node.actuators.lift
    assert b.node.faults & fp.Fault.RANGE and b.node.error_code == fp.ErrorCode.YAW_RATE_RANGE
    b.cmd()  # no spurious gap: the rejected command consumed its counter
    assert not b.node.faults & fp.Fault.COUNTER_GAP
    one = Bus(n_wheels=1)
    one.sync(); one.cmd(wheels=(1.0, 2.0)); one.sync()
    assert one.node.state is S.PRE_OPERATIONAL
    assert one.node.error_code == fp.ErrorCode.WHEEL_NOT_FITTED
    one.cmd(wheels=(1.0, 0.0)); one.sync()
    assert one.node.state is S.OPERATIONAL


def test_latched_hardware_fault_and_encoder_garbage():
    b = operational()
    out = b.node.report_fault(fp.Fault.OVERCURRENT)
    assert b.node.state is S.FAULT and fp.decode(*out[0]).error_code == fp.ErrorCode.OVERCURRENT
    b = operational()
    frames = b.node.feedback_frames(math.nan, 0.0, (0, 0), (0, 0), fp.PitchState.GROUNDED)
    assert b.node.state is S.FAULT and b.node.faults & fp.Fault.ENCODER
    assert [fp.frame_kind(f[0])[0] for f in frames] == ["Feedback", "WheelFeedback", "Heartbeat"]
    b = operational()
    fb = fp.decode(*b.node.feedback_frames(0.0, 99.0, (0, 0), (0, 0), fp.PitchState.GROUNDED)[0])
    assert b.node.state is S.OPERATIONAL and fb.yaw_rate == fp.signal_range("Feedback", "YawRate")[1]


def test_pitch_stall():
    b = operational(pitch_timeout_ticks=2)
    b.cmd(lift=True); b.sync()
    for _ in range(2):
        b.node.feedback_frames(0, 0, (0, 0), (0, 0), fp.PitchState.LIFTING)
    assert b.node.state is S.OPERATIONAL
    b.node.feedback_frames(0, 0, (0, 0), (0, 0), fp.PitchState.LIFTING)
    assert b.node.state is S.FAULT and b.node.faults & fp.Fault.PITCH_STALL


def test_feedback_frames_content_and_wheel_count():
    b = operational()
    frames = b.node.feedback_frames(0.25, -0.5, (7.0, 1.0), (3.0, -4.0), fp.PitchState.LIFTED)
    fb, wf = (fp.decode(*f) for f in frames)
    assert fb.node == b.id and math.isclose(fb.yaw, 0.25, abs_tol=1e-4) and fb.pitch is fp.PitchState.LIFTED
    assert math.isclose(wf.wheel_angle[0], 7.0 - 2 * math.pi, abs_tol=1e-4)
    assert math.isclose(wf.wheel_rate[1], -4.0, abs_tol=2e-3)
    z = Bus(n_wheels=0)
    z.sync()
    assert len(z.node.feedback_frames(0, 0)) == 1


def test_reboot():
    b = operational()
    b.send(fp.Reset(b.id, fp.ResetAction.REBOOT))
    assert b.node.state is S.BOOT and b.node.actuators == fp.Actuators()
    b.sync()
    assert b.node.state is S.PRE_OPERATIONAL


def test_sync_gap_reported():
    b = operational()
    b.tick += 3
    b.sync()
    assert b.node.faults & fp.Fault.SYNC_GAP and b.node.stats.sync_gaps == 3


def test_bad_frames_counted():
    b = operational()
    b.node.handle(fp.frame_id("Command", b.id), b"\x01\x02")
    b.node.handle(fp.SYNC_ID, b"\x01")
    b.node.handle(fp.frame_id("Reset", b.id), b"\x07")
    assert fp.decode(*b.node.heartbeat_frame()).bad_frame_count == 3
    assert b.node.faults & fp.Fault.BAD_FRAME and b.node.state is S.OPERATIONAL
    b.node.handle(fp.frame_id("Command", b.id + 1), b"\x01\x02")  # not ours: ignored
    assert b.node.stats.bad_frames == 3


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.one_of(st.integers(-5, 0x800), st.none(), st.text(max_size=2)),
                          st.one_of(st.binary(max_size=9), st.none(), st.integers())),
                max_size=60),
       st.integers(0, 2))
def test_never_raises_on_garbage_and_motors_safe_unless_operational(frames, n_wheels):
    node = fp.NodeStateMachine(1, n_wheels, timeout_ticks=2)
    for arb, data in frames:
        out = node.handle(arb, data)
        for f in out:
            fp.decode(*f)
        if node.state is not S.OPERATIONAL:
            assert node.actuators == fp.Actuators()
        lo, hi = fp.signal_range("Command", "YawRate")
        assert lo <= node.actuators.yaw_rate <= hi


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(["cmd", "cmd0", "sync", "estop", "release", "reset", "gap"]), max_size=80))
def test_random_host_sequences_keep_invariants(ops):
    b = Bus(timeout_ticks=3)
    for op in ops:
        if op == "cmd":
            b.cmd()
        elif op == "cmd0":
            b.cmd(enable=False)
        elif op == "sync":
            b.sync()
        elif op == "estop":
            b.send(fp.EStop(True))
        elif op == "release":
            b.send(fp.EStop(False))
        elif op == "reset":
            b.send(fp.Reset(0))
        else:
            b.counter += 3
        st_ = b.node.state
        if st_ is not S.OPERATIONAL:
            assert b.node.actuators == fp.Actuators()
        if b.node.estop_asserted:
            assert st_ is S.ESTOP
        if st_ is S.ESTOP:
            assert b.node.faults & fp.Fault.ESTOP
        if st_ is S.FAULT:
            assert b.node.faults & fp.LATCHED_FAULTS


def test_state_history_is_bounded_over_many_enable_cycles():
    """A node of a long run (a soak: a trip and a restart after another) keeps its last state changes only,
    and counts them all."""
    b = operational()
    cycles = 3 * fp.node.TRANSITIONS_KEPT
    for _ in range(cycles):
        b.cmd(enable=False)
        b.sync()
        assert b.node.state is S.PRE_OPERATIONAL
        b.cmd()
        b.sync()
        assert b.node.state is S.OPERATIONAL
    st = b.node.stats
    assert st.state_changes == 2 + 2 * cycles  # BOOT -> PRE_OPERATIONAL -> OPERATIONAL, then two a cycle
    assert len(st.transitions) == fp.node.TRANSITIONS_KEPT
    assert st.transitions[-1] == (S.PRE_OPERATIONAL, S.OPERATIONAL)
    assert st.transitions[-2] == (S.OPERATIONAL, S.PRE_OPERATIONAL)
