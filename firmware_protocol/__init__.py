"""firmware_protocol: the CAN contract between amrd and the segment servo nodes.

``amr.dbc`` (in this package) is the source of truth. This package gives:

* message dataclasses and enums (:mod:`.messages`), SI units;
* a codec, :func:`encode` / :func:`decode` (a fast path compiled from the DBC, proven
  byte-identical to cantools), plus python-can helpers;
* :class:`NodeStateMachine`, the reference node behaviour (the specification for firmware);
* :mod:`.busload`, bus-load figures computed from the DBC;
* ``python -m firmware_protocol.gen_c`` regenerates the C header / source for firmware.

It imports nothing from ``amrd`` or ``hil``. See README.md beside this file.
"""

from .messages import (
    ALL_FAULTS, FAULT_SIGNALS, LATCHED_FAULTS, WARNING_FAULTS, Command, EStop, ErrorCode, Fault,
    Feedback, Heartbeat, Message, NodeState, PitchState, ProtocolError, Reset, ResetAction, Sync,
    WheelFeedback,
)
from .codec import (
    COMMAND_BASE, DEFAULT_BITRATE, DEFAULT_CONTROL_RATE_HZ, ESTOP_ID, ESTOP_REPEAT_S,
    FEEDBACK_BASE, HEARTBEAT_BASE, HEARTBEAT_PERIOD_S, MAX_NODES, NODE_ID_MASK, PROTOCOL_VERSION,
    RESET_BASE, SYNC_ID, WHEEL_FEEDBACK_BASE, database, dbc_path, decode, decode_dbc, decode_raw,
    encode, encode_dbc, fast_decoder, fast_encoder, frame_id, frame_kind, from_can_message, message_name, signal_range,
    signal_scale, to_can_message, wrap_wheel_angle,
)
from .node import DEFAULT_SYNC_TIMEOUT_S, DEFAULT_TIMEOUT_TICKS, Actuators, NodeStateMachine

__all__ = [
    "ALL_FAULTS", "FAULT_SIGNALS", "LATCHED_FAULTS", "WARNING_FAULTS", "Command", "EStop",
    "ErrorCode", "Fault", "Feedback", "Heartbeat", "Message", "NodeState", "PitchState",
    "ProtocolError", "Reset", "ResetAction", "Sync", "WheelFeedback",
    "COMMAND_BASE", "DEFAULT_BITRATE", "DEFAULT_CONTROL_RATE_HZ", "ESTOP_ID", "ESTOP_REPEAT_S",
    "FEEDBACK_BASE", "HEARTBEAT_BASE", "HEARTBEAT_PERIOD_S", "MAX_NODES", "NODE_ID_MASK",
    "PROTOCOL_VERSION", "RESET_BASE", "SYNC_ID", "WHEEL_FEEDBACK_BASE", "database", "dbc_path",
    "decode", "decode_dbc", "decode_raw", "encode", "encode_dbc", "fast_decoder", "fast_encoder", "frame_id", "frame_kind",
    "from_can_message", "message_name", "signal_range", "signal_scale", "to_can_message",
    "wrap_wheel_angle",
    "DEFAULT_SYNC_TIMEOUT_S", "DEFAULT_TIMEOUT_TICKS", "Actuators", "NodeStateMachine",
]
