"""Reference node behaviour: the specification for segment firmware, and the HIL's virtual node.

Pure Python, no I/O, no clock of its own: frames go in through :meth:`NodeStateMachine.handle`,
sensor readings through :meth:`NodeStateMachine.feedback_frames`, time (optional) through the
``now`` arguments. Every call returns the frames the node transmits as ``(id, bytes)`` pairs.

States (Heartbeat.State) and what moves them::

    BOOT --first SYNC--> PRE_OPERATIONAL      (FAULT instead if a latched fault was reported)
    PRE_OPERATIONAL --valid Command enable=1, at the next SYNC--> OPERATIONAL
    OPERATIONAL --valid Command enable=0, at the next SYNC--> PRE_OPERATIONAL
    OPERATIONAL --timeout_ticks SYNCs without a valid Command--> FAULT (COMMAND_TIMEOUT)
    OPERATIONAL --no SYNC for sync_timeout s (poll(now))--> FAULT (COMMAND_TIMEOUT, SYNC_TIMEOUT)
    any --latched fault (report_fault, sensor garbage, pitch stall)--> FAULT
    any --EStop(active=1), or a malformed EStop frame--> ESTOP           (immediately)
    FAULT / ESTOP --Reset CLEAR_FAULTS--> PRE_OPERATIONAL   (refused while the e-stop is asserted)
    any --Reset REBOOT--> BOOT                              (refused while the e-stop is asserted)

After leaving FAULT / ESTOP by a Reset (``require_enable_edge=True``, the default) the node
needs one valid Command with enable=0 before an enable=1 one makes it OPERATIONAL again, so a
host that kept streaming enable=1 does not restart the robot by surprise. After boot the first
valid enable=1 Command suffices.

Only in OPERATIONAL do the actuators follow a command; in every other state (and from the
instant a timeout, fault or e-stop happens) :attr:`NodeStateMachine.actuators` is zero rates,
wheels grounded.
"""

from __future__ import annotations

import math
import sys
from collections import deque
from dataclasses import dataclass, field

from . import codec, codec_fd
from .feedback_pack import feedback_packer
from .node_frames import NodeFrames
from .messages import (
    LATCHED_FAULTS, WARNING_FAULTS, ErrorCode, Fault, Heartbeat, NodeState, PitchState, ResetAction,
)

Frame = tuple[int, bytes]

# the states as module constants (an enum member read as a class attribute goes through the enum's metaclass, ~10x a
# global's cost, on every frame and SYNC of every node)
_S_BOOT, _S_PRE_OPERATIONAL, _S_OPERATIONAL = NodeState.BOOT, NodeState.PRE_OPERATIONAL, NodeState.OPERATIONAL
_S_FAULT, _S_ESTOP = NodeState.FAULT, NodeState.ESTOP

DEFAULT_TIMEOUT_TICKS = 5
DEFAULT_SYNC_TIMEOUT_S = 0.1

_FAULT_CODES = {
    Fault.OVERCURRENT: ErrorCode.OVERCURRENT, Fault.ENCODER: ErrorCode.ENCODER,
    Fault.OVERTEMPERATURE: ErrorCode.OVERTEMPERATURE, Fault.UNDERVOLTAGE: ErrorCode.UNDERVOLTAGE,
    Fault.PITCH_STALL: ErrorCode.PITCH_STALL, Fault.COMMAND_TIMEOUT: ErrorCode.COMMAND_TIMEOUT,
    Fault.ESTOP: ErrorCode.ESTOP, Fault.COUNTER_GAP: ErrorCode.COUNTER_GAP,
    Fault.RANGE: ErrorCode.YAW_RATE_RANGE, Fault.SYNC_GAP: ErrorCode.SYNC_GAP,
    Fault.BAD_FRAME: ErrorCode.BAD_VALUE,
}


@dataclass(frozen=True)
class Actuators:
    """What the motors must do now."""

    yaw_rate: float = 0.0                        # rad/s
    wheel_rate: tuple[float, float] = (0.0, 0.0)  # rad/s
    lift: bool = False                           # pitch joint: True = lift, False = ground
    enabled: bool = False                        # power stage enabled (OPERATIONAL)


SAFE = Actuators()


_ANY = (-sys.float_info.max, sys.float_info.max)  # a wheel angle: any finite value (it wraps)
_FMIN, _FMAX = _ANY

class PendingSetpoint:
    """A validated set-point as the node keeps it for the next SYNC (a Command's fields without its node)."""

    __slots__ = ("yaw_rate", "wheel_rate", "lift", "enable", "counter")

    def __init__(self, yaw_rate: float, wheel_rate: tuple[float, float], lift: bool, enable: bool, counter: int):
        self.yaw_rate = yaw_rate
        self.wheel_rate = wheel_rate
        self.lift = lift
        self.enable = enable
        self.counter = counter


TRANSITIONS_KEPT = 64  # the last state changes a node keeps (a soak's trips and restarts must not grow it)


@dataclass
class NodeStats:
    """Unbounded counters (the heartbeat carries them modulo 256); `transitions` is the last
    TRANSITIONS_KEPT state changes only (a node of a long run changes state at every trip and restart),
    `state_changes` counts them all."""

    frames: int = 0          # frames passed to handle()
    ignored: int = 0         # frames for other nodes / other ids
    bad_frames: int = 0      # malformed frames addressed to this node
    gaps: int = 0            # commands lost (sum of counter gaps)
    rejected: int = 0        # commands rejected (range, repeat, wheel not fitted)
    accepted: int = 0        # valid commands
    sync_gaps: int = 0       # SYNC ticks lost
    timeouts: int = 0
    state_changes: int = 0
    transitions: deque = field(default_factory=lambda: deque(maxlen=TRANSITIONS_KEPT))  # the last (from, to)


class NodeStateMachine:
    """One segment node. See the module docstring for the state machine.

    ``timeout_ticks``: consecutive SYNCs without a valid Command, while OPERATIONAL, after which
    the node stops (COMMAND_TIMEOUT). ``sync_timeout``: seconds without a SYNC, while
    OPERATIONAL, after which :meth:`poll` stops the node (only when ``now`` timestamps are
    given; None disables). ``pitch_timeout_ticks``: SYNC-feedback cycles the pitch joint may
    take to reach the requested position before PITCH_STALL (None disables).

    ``protocol``: 1 (classic CAN, :mod:`.codec`) or 2 (CAN FD, :mod:`.codec_fd`). In protocol 2
    the node's set-points come in its slot of the broadcast SyncCommand (nodes 1..8: validated
    like a Command with counter = Tick mod 256, then applied by the same frame as its SYNC) or of
    CommandHigh (nodes 9..16: validated and kept like a Command, applied at the next
    SyncCommand); it answers with one Feedback frame carrying the wheel state too. States,
    validation, timeouts and faults are the same in both.
    """

    def __init__(self, node_id: int, n_wheels: int, timeout_ticks: int = DEFAULT_TIMEOUT_TICKS,
                 sync_timeout: float | None = DEFAULT_SYNC_TIMEOUT_S,
                 require_enable_edge: bool = True, pitch_timeout_ticks: int | None = None,
                 protocol: int = 1):
        if protocol not in (1, 2):
            raise ValueError(f"protocol must be 1 (classic CAN) or 2 (CAN FD), got {protocol!r}")
        p = codec if protocol == 1 else codec_fd
        if isinstance(node_id, bool) or not isinstance(node_id, int) \
                or not 1 <= node_id <= p.MAX_NODES:
            raise ValueError(f"node_id must be 1..{p.MAX_NODES}, got {node_id!r}")
        if n_wheels not in (0, 1, 2):
            raise ValueError(f"n_wheels must be 0, 1 or 2, got {n_wheels!r}")
        if isinstance(timeout_ticks, bool) or not isinstance(timeout_ticks, int) \
                or not 1 <= timeout_ticks <= 255:
            raise ValueError(f"timeout_ticks must be 1..255, got {timeout_ticks!r}")
        if sync_timeout is not None and not sync_timeout > 0:
            raise ValueError(f"sync_timeout must be > 0 s or None, got {sync_timeout!r}")
        if pitch_timeout_ticks is not None and pitch_timeout_ticks < 1:
            raise ValueError(f"pitch_timeout_ticks must be >= 1 or None, got {pitch_timeout_ticks!r}")
        self.node_id = node_id
        self.n_wheels = n_wheels
        self.timeout_ticks = timeout_ticks
        self.sync_timeout = sync_timeout
        self.require_enable_edge = require_enable_edge
        self.pitch_timeout_ticks = pitch_timeout_ticks
        self.protocol = protocol
        self._p = p
        self._fd = protocol == 2
        cmd_kind = "SyncCommand" if self._fd else "Command"
        self._frames = NodeFrames(node_id, protocol)
        # protocol 2's frames of every tick, decoded without NodeFrames' general dispatch (`handle`'s fast path):
        # the SyncCommand (this node's slot and the Tick, or the Tick alone) and the CommandHigh slot
        self._sync_id = self._high_id = None
        if self._fd:
            slot_id, self._slot_len, self._slot_dec = codec_fd.slot_decoder(node_id)
            self._tick_len, self._tick_dec = codec_fd.tick_decoder()
            self._sync_id = codec_fd.SYNC_ID
            self._sync_slot = slot_id == codec_fd.SYNC_ID  # nodes 1..8: the SyncCommand carries the slot
            self._sync_len = self._slot_len if self._sync_slot else self._tick_len
            self._high_id = None if self._sync_slot else slot_id
        self._pack_feedback = feedback_packer(p, node_id, n_wheels)  # Feedback (+ WheelFeedback) of valid readings
        self._yaw_range = p.signal_range("Feedback", "Yaw")
        self._yaw_rate_range = p.signal_range("Feedback", "YawRate")
        self._wheel_rate_range = p.signal_range("Feedback" if self._fd else "WheelFeedback", "WheelRate0")
        self._cmd_yaw = p.signal_range(cmd_kind, "YawRate")
        self._cmd_wheel = p.signal_range(cmd_kind, "WheelRate0")
        self._cmd_tol = p.signal_scale(cmd_kind, "WheelRate0") * 1e-6
        # the accepted set-points' bounds: the command ranges widened by the tolerance, once
        self._yaw_ok = (self._cmd_yaw[0] - self._cmd_tol, self._cmd_yaw[1] + self._cmd_tol)
        self._wheel_ok = (self._cmd_wheel[0] - self._cmd_tol, self._cmd_wheel[1] + self._cmd_tol)
        self.stats = NodeStats()
        self._estop_asserted = False
        self._boot()

    # ------------------------------------------------------------------ state
    def _boot(self) -> None:
        self._state = _S_BOOT
        self._faults = Fault.NONE
        self._error_code = int(ErrorCode.NONE)
        self._pending: PendingSetpoint | None = None
        self._active: PendingSetpoint | None = None
        self._last_counter: int | None = None
        self._applied_counter = 0
        self._ticks_since_command = 0
        self._last_tick: int | None = None
        self._last_sync_time: float | None = None
        self._rearm_required = False
        self._pitch_mismatch = 0
        self._gap_count = 0
        self._reject_count = 0
        self._bad_frame_count = 0

    @property
    def state(self) -> NodeState:
        return self._state

    @property
    def faults(self) -> Fault:
        return self._faults

    @property
    def error_code(self) -> int:
        return self._error_code

    @property
    def estop_asserted(self) -> bool:
        """True while the last EStop frame seen said asserted."""
        return self._estop_asserted

    @property
    def applied_counter(self) -> int:
        """Counter of the Command in effect (echoed in Feedback.counter)."""
        return self._applied_counter

    @property
    def actuators(self) -> Actuators:
        a = self._active
        if self._state is not _S_OPERATIONAL or a is None:
            return SAFE
        return Actuators(a.yaw_rate, a.wheel_rate, a.lift, True)

    @property
    def setpoint(self) -> PendingSetpoint | None:
        """The set-point the motors follow (None: stopped): `actuators` without building one, for a caller that
        reads it at every SYNC."""
        return self._active if self._state is _S_OPERATIONAL else None

    def _set_state(self, new: NodeState) -> None:
        if new is not self._state:
            self.stats.transitions.append((self._state, new))
            self.stats.state_changes += 1
            self._state = new
        if new is not _S_OPERATIONAL:
            self._active = None

    def _latch(self, fault: Fault, code: int) -> None:
        """Latched fault: FAULT (or ESTOP), motors stop at once."""
        self._faults |= fault
        self._error_code = int(code)
        if fault & Fault.ESTOP:
            self._set_state(_S_ESTOP)
        elif self._state is not _S_ESTOP:
            self._set_state(_S_FAULT)
        self._pending = None

    def _warn(self, fault: Fault, code: int) -> None:
        self._faults |= fault
        self._error_code = int(code)

    def _bad_frame(self, code: ErrorCode) -> None:
        self.stats.bad_frames += 1
        self._bad_frame_count = (self._bad_frame_count + 1) & 0xFF
        self._warn(Fault.BAD_FRAME, code)

    def _reject(self, code: ErrorCode) -> None:
        self.stats.rejected += 1
        self._reject_count = (self._reject_count + 1) & 0xFF
        self._warn(Fault.RANGE if code is not ErrorCode.COUNTER_REPEAT else Fault.COUNTER_GAP, code)

    # ------------------------------------------------------------------ inputs
    def handle(self, arbitration_id: int, data: bytes, now: float | None = None) -> list[Frame]:
        """Process one received frame; returns the frames sent in response (a Heartbeat on a
        state change). Never raises: malformed frames addressed to this node are counted
        (Heartbeat.BadFrameCount) and flagged (Fault.BAD_FRAME); other ids are ignored."""
        before = self._state
        self.stats.frames += 1
        if type(data) is bytes and type(arbitration_id) is int:  # protocol 2's tick frames: decoded here
            if arbitration_id == self._sync_id and len(data) == self._sync_len:
                if self._sync_slot:  # the slot (counter = Tick mod 256), then the SYNC
                    tick, yaw, w0, w1, enable, lift = self._slot_dec(data, False)
                    self._accept(tick & 0xFF, yaw, w0, w1, enable, lift)
                else:
                    tick = self._tick_dec(data, False)[0]
                self._on_sync(tick, now)
                return [self.heartbeat_frame()] if self._state is not before else []
            if arbitration_id == self._high_id and len(data) == self._slot_len:
                self._accept(*self._slot_dec(data, False))
                return [self.heartbeat_frame()] if self._state is not before else []
        self._dispatch(arbitration_id, data, now)
        return [self.heartbeat_frame()] if self._state is not before else []

    def _dispatch(self, arb, data, now) -> None:
        kind, *a = self._frames.decode(arb, data)
        if kind == "estop":
            if a[1]:
                self._bad_frame(ErrorCode.BAD_LENGTH)
            self._on_estop(a[0])
        elif kind == "sync":
            self._on_sync(a[0], now)
        elif kind == "setpoint":
            self._accept(*a)
        elif kind == "sync_setpoint":
            self._accept(*a[0])
            self._on_sync(a[1], now)
        elif kind == "reset":
            self._on_reset(ResetAction(a[0]))
        elif kind == "bad":
            self._bad_frame(a[0])
        else:
            self.stats.ignored += 1

    def _on_estop(self, active: bool) -> None:
        self._estop_asserted = active
        if active and self._state is not _S_ESTOP:
            self._latch(Fault.ESTOP, ErrorCode.ESTOP)

    def _on_reset(self, action: ResetAction) -> None:
        if self._estop_asserted:
            self._error_code = int(ErrorCode.RESET_REFUSED)
            return
        if action is ResetAction.REBOOT:
            self._boot()
            self._set_state(_S_BOOT)
            return
        was = self._state
        self._faults = Fault.NONE
        self._error_code = int(ErrorCode.NONE)
        self._pitch_mismatch = 0
        if was in (_S_FAULT, _S_ESTOP):
            self._pending = None
            self._last_counter = None  # the host may restart its counter
            self._ticks_since_command = 0
            self._rearm_required = self.require_enable_edge
            self._set_state(_S_PRE_OPERATIONAL)

    def _accept(self, counter: int, yaw: float, w0: float, w1: float, enable, lift) -> None:
        """Validate one set-point (a Command, or a protocol-2 slot) and keep it for the next SYNC."""
        if self._state is _S_BOOT:
            self.stats.ignored += 1
            return
        if self._last_counter is not None:
            d = (counter - self._last_counter) & 0xFF
            if d == 0:
                self._reject(ErrorCode.COUNTER_REPEAT)
                return
            if d != 1:
                self.stats.gaps += d - 1
                self._gap_count = (self._gap_count + d - 1) & 0xFF
                self._warn(Fault.COUNTER_GAP, ErrorCode.COUNTER_GAP)
        self._last_counter = counter
        lo, hi = self._yaw_ok
        if not lo <= yaw <= hi:
            self._reject(ErrorCode.YAW_RATE_RANGE)
            return
        lo, hi = self._wheel_ok
        if not (lo <= w0 <= hi and lo <= w1 <= hi):
            self._reject(ErrorCode.WHEEL_RATE_RANGE)
            return
        if (self.n_wheels < 1 and w0 != 0) or (self.n_wheels < 2 and w1 != 0):
            self._reject(ErrorCode.WHEEL_NOT_FITTED)
            return
        self.stats.accepted += 1
        if self._state in (_S_PRE_OPERATIONAL, _S_OPERATIONAL):
            self._pending = PendingSetpoint(yaw, (w0, w1), bool(lift), bool(enable), counter)

    def _on_sync(self, tick: int, now: float | None) -> None:
        if self._last_tick is not None and tick != (self._last_tick + 1) & 0xFFFF:
            self.stats.sync_gaps += (tick - self._last_tick - 1) & 0xFFFF
            self._warn(Fault.SYNC_GAP, ErrorCode.SYNC_GAP)
        self._last_tick = tick
        if now is not None:
            self._last_sync_time = now
        st = self._state
        if st is _S_BOOT:
            self._set_state(_S_FAULT if self._faults & LATCHED_FAULTS
                            else _S_PRE_OPERATIONAL)
            return
        pending, self._pending = self._pending, None
        if st not in (_S_PRE_OPERATIONAL, _S_OPERATIONAL):
            return
        if pending is not None:
            self._ticks_since_command = 0
            self._applied_counter = pending.counter
            if not pending.enable:
                self._rearm_required = False
                self._set_state(_S_PRE_OPERATIONAL)
            elif self._rearm_required:
                self._error_code = int(ErrorCode.ENABLE_EDGE_REQUIRED)
                self._set_state(_S_PRE_OPERATIONAL)
            else:
                if st is not _S_OPERATIONAL:
                    self._set_state(_S_OPERATIONAL)
                self._active = pending
        elif st is _S_OPERATIONAL:
            self._ticks_since_command += 1
            if self._ticks_since_command >= self.timeout_ticks:
                self.stats.timeouts += 1
                self._latch(Fault.COMMAND_TIMEOUT, ErrorCode.COMMAND_TIMEOUT)

    def poll(self, now: float) -> list[Frame]:
        """Local timer (firmware: a periodic timer, a few times per tick): stops the node if no
        SYNC arrived for ``sync_timeout`` s while OPERATIONAL. Needs SYNCs handled with
        ``now`` on the same clock."""
        before = self._state
        if (self.sync_timeout is not None and self._state is _S_OPERATIONAL
                and self._last_sync_time is not None
                and now - self._last_sync_time > self.sync_timeout):
            self.stats.timeouts += 1
            self._latch(Fault.COMMAND_TIMEOUT, ErrorCode.SYNC_TIMEOUT)
        return [self.heartbeat_frame()] if self._state is not before else []

    def report_fault(self, fault: Fault, error_code: int | None = None) -> list[Frame]:
        """A locally detected fault (over-current, encoder, ...). Latched faults stop the node
        (FAULT); warnings are only flagged. Returns a Heartbeat if the state changed."""
        before = self._state
        fault = Fault(fault)
        code = int(error_code) if error_code is not None else int(
            next((c for f, c in _FAULT_CODES.items() if fault & f), ErrorCode.NONE))
        if fault & Fault.ESTOP:
            self._on_estop(True)
        elif fault & LATCHED_FAULTS:
            self._latch(fault & LATCHED_FAULTS, code)
            self._faults |= fault & WARNING_FAULTS
        elif fault:
            self._warn(fault, code)
        return [self.heartbeat_frame()] if self._state is not before else []

    # ------------------------------------------------------------------ outputs
    def _sensor(self, v, rng, clamp: bool) -> tuple[float, bool]:
        """(value to send, ok). Non-finite -> 0 and not ok; out of range -> saturated, ok
        only if ``clamp`` (a rate may saturate; an angle out of range is an encoder fault)."""
        if type(v) is float and rng[0] <= v <= rng[1]:  # a finite reading in range, the usual one
            return v, True
        try:
            v = float(v)
        except (TypeError, ValueError):
            return 0.0, False
        if not math.isfinite(v):
            return 0.0, False
        lo, hi = rng
        if v < lo or v > hi:
            return min(max(v, lo), hi), clamp
        return v, True

    def feedback_frames(self, yaw: float, yaw_rate: float, wheel_angle=(0.0, 0.0),
                        wheel_rate=(0.0, 0.0), pitch: PitchState = PitchState.GROUNDED
                        ) -> list[Frame]:
        """Frames to send after a SYNC, from the sensor readings: Feedback, then WheelFeedback
        (nodes with wheels), then a Heartbeat if the readings caused a state change. Readings
        that are not finite, a yaw outside the DBC range or an invalid pitch latch
        Fault.ENCODER; rates saturate at the DBC range. Nothing in BOOT."""
        if self._state is _S_BOOT:
            return []
        before = self._state
        nw = self.n_wheels
        ylo, yhi = self._yaw_range
        rlo, rhi = self._yaw_rate_range
        wlo, whi = self._wheel_rate_range
        if (type(yaw) is float and ylo <= yaw <= yhi and type(yaw_rate) is float and rlo <= yaw_rate <= rhi
                and (nw == 0 or (type(wheel_angle[0]) is float and _FMIN <= wheel_angle[0] <= _FMAX
                                 and type(wheel_rate[0]) is float and wlo <= wheel_rate[0] <= whi))
                and (nw < 2 or (type(wheel_angle[1]) is float and _FMIN <= wheel_angle[1] <= _FMAX
                                and type(wheel_rate[1]) is float and wlo <= wheel_rate[1] <= whi))):
            # the usual readings, every one a finite float in range: what `_sensor` passes as it is
            y, yr, ok = yaw, yaw_rate, True
            wa0 = wa1 = wr0 = wr1 = 0.0
            if nw:
                wa0, wr0 = wheel_angle[0], wheel_rate[0]
                if nw > 1:
                    wa1, wr1 = wheel_angle[1], wheel_rate[1]
        else:
            y, yr, ok, wa0, wa1, wr0, wr1 = _sensed_readings(self, yaw, yaw_rate, wheel_angle, wheel_rate)
        if type(pitch) is PitchState:
            p = pitch
        else:
            try:
                p = PitchState(pitch)
            except ValueError:
                p, ok = PitchState.GROUNDED, False
        if not ok:
            self._latch(Fault.ENCODER, ErrorCode.ENCODER)
        if self.pitch_timeout_ticks is not None:
            target = PitchState.LIFTED if self.actuators.lift else PitchState.GROUNDED
            self._pitch_mismatch = 0 if p is target else self._pitch_mismatch + 1
            if self._pitch_mismatch > self.pitch_timeout_ticks:
                self._latch(Fault.PITCH_STALL, ErrorCode.PITCH_STALL)
        out = self._pack_feedback(y, yr, p, self._faults, self._applied_counter, wa0, wa1, wr0, wr1)
        if self._state is not before:
            out.append(self.heartbeat_frame())
        return out

    def heartbeat(self) -> Heartbeat:
        return Heartbeat(self.node_id, self._state, self._error_code, self._p.PROTOCOL_VERSION,
                         self.n_wheels, self.timeout_ticks, self._gap_count, self._reject_count,
                         self._bad_frame_count)

    def heartbeat_frame(self) -> Frame:
        """The Heartbeat frame (send every HEARTBEAT_PERIOD_S, and at power-on in BOOT)."""
        return self._p.encode(self.heartbeat())

    def __repr__(self) -> str:
        return (f"NodeStateMachine(node_id={self.node_id}, state={self._state.name}, "
                f"faults={self._faults!r})")


def _sensed_readings(node: NodeStateMachine, yaw, yaw_rate, wheel_angle, wheel_rate) -> tuple:
    """(yaw, yaw rate, ok, wa0, wa1, wr0, wr1) a node sends, each reading through its `_sensor` (the path of
    readings that are not all finite floats in range)."""
    sensor = node._sensor
    y, ok = sensor(yaw, node._yaw_range, False)
    yr, g = sensor(yaw_rate, node._yaw_rate_range, True); ok &= g
    wa0 = wa1 = wr0 = wr1 = 0.0
    nw = node.n_wheels
    if nw:
        wrr = node._wheel_rate_range
        wa0, g = sensor(wheel_angle[0], _ANY, True); ok &= g
        wr0, g = sensor(wheel_rate[0], wrr, True); ok &= g
        if nw > 1:
            wa1, g = sensor(wheel_angle[1], _ANY, True); ok &= g
            wr1, g = sensor(wheel_rate[1], wrr, True); ok &= g
    return y, yr, ok, wa0, wa1, wr0, wr1
