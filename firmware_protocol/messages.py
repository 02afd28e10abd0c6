"""Message types, enums and the protocol exception.

All physical quantities are SI: angles in rad, rates in rad/s. Node ids are 1..MAX_NODES;
node 0 means "all nodes" (only in :class:`Reset`).

The dataclasses do not validate on construction (so that a caller can build an out-of-range
message and see :func:`firmware_protocol.encode` reject it); :func:`encode` is the gate.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class ProtocolError(ValueError):
    """The only exception :func:`firmware_protocol.decode` raises; :func:`encode` raises it too.

    ``str(err)`` says what is wrong and where. Attributes, for programs:

    * ``kind``: one of ``"unknown_id"``, ``"length"``, ``"range"``, ``"type"``, ``"frame"``
    * ``arbitration_id``: the CAN id concerned, or None
    * ``message``: the DBC message name, or None
    * ``signal``: the DBC signal name concerned (range / type errors), or None
    * ``value``: the offending value, or None
    """

    def __init__(self, text: str, *, kind: str, arbitration_id: int | None = None,
                 message: str | None = None, signal: str | None = None, value=None):
        super().__init__(text)
        self.kind = kind
        self.arbitration_id = arbitration_id
        self.message = message
        self.signal = signal
        self.value = value


class PitchState(enum.IntEnum):
    """Pitch joint state as reported in Feedback.Pitch (wire values)."""

    GROUNDED = 0
    LIFTING = 1   # in transition, towards LIFTED
    LIFTED = 2
    GROUNDING = 3  # in transition, towards GROUNDED


class NodeState(enum.IntEnum):
    """Node state as reported in Heartbeat.State (wire values)."""

    BOOT = 0
    PRE_OPERATIONAL = 1
    OPERATIONAL = 2
    FAULT = 3
    ESTOP = 4


class ResetAction(enum.IntEnum):
    """Reset.Action (wire values)."""

    CLEAR_FAULTS = 1
    REBOOT = 2


class Fault(enum.IntFlag):
    """Feedback fault bits (bit i = DBC signal at start bit 32 + i of Feedback_k).

    Latched faults (:data:`LATCHED_FAULTS`) put the node in FAULT (ESTOP for ``ESTOP``) and
    stay until a Reset. Warnings (:data:`WARNING_FAULTS`) are sticky until a Reset but do not
    change the node state.
    """

    NONE = 0
    COMMAND_TIMEOUT = 1 << 0
    COUNTER_GAP = 1 << 1
    RANGE = 1 << 2
    ESTOP = 1 << 3
    OVERCURRENT = 1 << 4
    ENCODER = 1 << 5
    OVERTEMPERATURE = 1 << 6
    UNDERVOLTAGE = 1 << 7
    PITCH_STALL = 1 << 8
    SYNC_GAP = 1 << 9
    BAD_FRAME = 1 << 10


LATCHED_FAULTS = (Fault.COMMAND_TIMEOUT | Fault.ESTOP | Fault.OVERCURRENT | Fault.ENCODER
                  | Fault.OVERTEMPERATURE | Fault.UNDERVOLTAGE | Fault.PITCH_STALL)
WARNING_FAULTS = Fault.COUNTER_GAP | Fault.RANGE | Fault.SYNC_GAP | Fault.BAD_FRAME
ALL_FAULTS = LATCHED_FAULTS | WARNING_FAULTS

#: Fault member -> DBC signal name in Feedback_k.
FAULT_SIGNALS: dict[Fault, str] = {
    Fault.COMMAND_TIMEOUT: "FaultCommandTimeout",
    Fault.COUNTER_GAP: "FaultCounterGap",
    Fault.RANGE: "FaultRange",
    Fault.ESTOP: "FaultEStop",
    Fault.OVERCURRENT: "FaultOvercurrent",
    Fault.ENCODER: "FaultEncoder",
    Fault.OVERTEMPERATURE: "FaultOvertemperature",
    Fault.UNDERVOLTAGE: "FaultUndervoltage",
    Fault.PITCH_STALL: "FaultPitchStall",
    Fault.SYNC_GAP: "FaultSyncGap",
    Fault.BAD_FRAME: "FaultBadFrame",
}


class ErrorCode(enum.IntEnum):
    """Heartbeat.ErrorCode: the most recent error event since the last Reset (wire values).

    Decoding returns a plain ``int`` (a newer firmware may send codes this table lacks);
    ``ErrorCode(x)`` names a known one.
    """

    NONE = 0
    COMMAND_TIMEOUT = 1       # no valid command for timeout_ticks SYNCs while OPERATIONAL
    SYNC_TIMEOUT = 2          # no SYNC for sync_timeout seconds while OPERATIONAL
    COUNTER_GAP = 3           # command counter skipped values (commands lost)
    COUNTER_REPEAT = 4        # command counter repeated: command rejected
    YAW_RATE_RANGE = 5        # command rejected: YawRate out of range
    WHEEL_RATE_RANGE = 6      # command rejected: a WheelRate out of range
    WHEEL_NOT_FITTED = 7      # command rejected: non-zero rate for a wheel this node lacks
    BAD_LENGTH = 8            # frame addressed to this node with the wrong DLC
    BAD_VALUE = 9             # frame addressed to this node with an undecodable value
    ESTOP = 10                # e-stop received
    RESET_REFUSED = 11        # Reset refused: the e-stop is still asserted
    SYNC_GAP = 12             # SYNC tick skipped values
    OVERCURRENT = 13
    ENCODER = 14
    OVERTEMPERATURE = 15
    UNDERVOLTAGE = 16
    PITCH_STALL = 17
    ENABLE_EDGE_REQUIRED = 18  # enable=1 ignored after a fault reset until an enable=0 command


@dataclass(frozen=True)
class Command:
    """Host -> node set-points; take effect at the next SYNC."""

    node: int
    yaw_rate: float                   # rad/s, [-6, 6], LSB 0.0002
    wheel_rate: tuple[float, float]   # rad/s, [-60, 60], LSB 0.002
    lift: bool                        # True = lift the wheel axis, False = ground it
    enable: bool
    counter: int                      # 0..255, rolling, +1 per command to this node


@dataclass(frozen=True)
class Sync:
    """Host control-tick SYNC (broadcast)."""

    tick: int  # 0..65535, rolling


@dataclass(frozen=True)
class Feedback:
    """Node -> host joint state, once per SYNC."""

    node: int
    yaw: float            # rad, [-3.1416, 3.1416], LSB 0.0001
    yaw_rate: float       # rad/s, [-6.5536, 6.5534], LSB 0.0002
    pitch: PitchState
    faults: Fault
    counter: int          # counter of the Command in effect (applied at the last SYNC)


@dataclass(frozen=True)
class WheelFeedback:
    """Node -> host wheel state, once per SYNC, from nodes with >= 1 wheel.

    ``wheel_angle`` is modulo 2*pi in [0, 2*pi) (LSB 2*pi/65536); :func:`encode` wraps any
    finite angle. ``wheel_rate`` in [-65.536, 65.534] rad/s, LSB 0.002.
    """

    node: int
    wheel_angle: tuple[float, float]
    wheel_rate: tuple[float, float]


@dataclass(frozen=True)
class Heartbeat:
    """Node -> host state, every HEARTBEAT_PERIOD_S and at once on every state change."""

    node: int
    state: NodeState
    error_code: int
    protocol_version: int
    n_wheels: int = 0
    timeout_ticks: int = 0
    gap_count: int = 0        # commands lost, rolling mod 256
    reject_count: int = 0     # commands rejected, rolling mod 256
    bad_frame_count: int = 0  # malformed frames addressed to the node, rolling mod 256


@dataclass(frozen=True)
class EStop:
    """Broadcast emergency stop. Latched on the nodes until a Reset after release."""

    active: bool


@dataclass(frozen=True)
class Reset:
    """Reset / fault-clear; node 0 = all nodes."""

    node: int
    action: ResetAction = ResetAction.CLEAR_FAULTS


Message = Command | Sync | Feedback | WheelFeedback | Heartbeat | EStop | Reset


# --------------------------------------------------------------------------- protocol 2 (CAN FD)

@dataclass(frozen=True)
class Setpoint:
    """One node's set-points in a protocol-2 SyncCommand / CommandHigh slot (as Command, without
    node and counter: the slot says the node, the frame's Tick / Counter the sequence)."""

    yaw_rate: float = 0.0                        # rad/s, [-6, 6], LSB 0.0002
    wheel_rate: tuple[float, float] = (0.0, 0.0)  # rad/s, [-60, 60], LSB 0.002
    lift: bool = False
    enable: bool = False


@dataclass(frozen=True)
class SyncCommand:
    """Protocol 2: the control-tick SYNC with the set-points of nodes 1..8 (``setpoints[k - 1]``;
    :func:`firmware_protocol.codec_fd.encode` pads a shorter tuple with disabled zero slots)."""

    tick: int                            # 0..65535, rolling
    setpoints: tuple[Setpoint, ...] = ()


@dataclass(frozen=True)
class CommandHigh:
    """Protocol 2: the set-points of nodes 9..16 (``setpoints[k - 9]``), sent before the
    SyncCommand whose Tick mod 256 is ``counter``."""

    counter: int                         # 0..255
    setpoints: tuple[Setpoint, ...] = ()


@dataclass(frozen=True)
class FeedbackFD:
    """Protocol 2: node -> host joint, wheel and fault state, once per SYNC (what protocol 1's
    Feedback + WheelFeedback carry, in one 16-byte frame). ``counter`` = Tick mod 256 of the
    SYNC whose set-points are in effect."""

    node: int
    yaw: float
    yaw_rate: float
    pitch: PitchState
    faults: Fault
    counter: int
    wheel_angle: tuple[float, float] = (0.0, 0.0)
    wheel_rate: tuple[float, float] = (0.0, 0.0)


MessageFD = SyncCommand | CommandHigh | FeedbackFD | Heartbeat | EStop | Reset
