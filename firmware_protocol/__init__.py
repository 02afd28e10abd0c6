"""firmware_protocol: the CAN contract between amrd and the segment servo nodes.

``amr.dbc`` (in this package) is the source of truth. This package gives:

* message dataclasses and enums (:mod:`.messages`), SI units;
* a codec, :func:`encode` / :func:`decode` (a fast path compiled from the DBC, proven
  byte-identical to cantools), plus python-can helpers;
* :class:`NodeStateMachine`, the reference node behaviour (the specification for firmware);
* :mod:`.busload`, bus-load figures computed from the DBC;
* ``python -m firmware_protocol.gen_c`` regenerates the C header / source for firmware;
* protocol version 2 (CAN FD, ``amr_fd.dbc``, :mod:`.codec_fd`): one broadcast SyncCommand per
  tick carrying the SYNC and every node's set-points, one Feedback per node;
  :func:`protocol` returns the codec module of a version (1 is the default everywhere).

It imports nothing from ``amrd`` or ``hil``. See README.md beside this file.
"""

from .messages import (
    ALL_FAULTS, FAULT_SIGNALS, LATCHED_FAULTS, WARNING_FAULTS, Command, CommandHigh, EStop,
    ErrorCode, Fault, Feedback, FeedbackFD, Heartbeat, Message, MessageFD, NodeState, PitchState,
    ProtocolError, Reset, ResetAction, Setpoint, Sync, SyncCommand, WheelFeedback,
)
from .codec import (
    COMMAND_BASE, DEFAULT_BITRATE, DEFAULT_CONTROL_RATE_HZ, ESTOP_ID, ESTOP_REPEAT_S,
    FEEDBACK_BASE, HEARTBEAT_BASE, HEARTBEAT_PERIOD_S, MAX_NODES, NODE_ID_MASK, PROTOCOL_VERSION,
    RESET_BASE, SYNC_ID, WHEEL_FEEDBACK_BASE, database, dbc_path, records, decode, decode_dbc, decode_raw,
    encode, encode_dbc, fast_decoder, fast_encoder, frame_id, frame_kind, from_can_message, message_name, signal_range,
    signal_scale, to_can_message, wrap_wheel_angle,
)
from . import codec as _codec_v1, codec_fd
from .node import DEFAULT_SYNC_TIMEOUT_S, DEFAULT_TIMEOUT_TICKS, Actuators, NodeStateMachine

#: protocol versions: 1 = classic CAN (amr.dbc), 2 = CAN FD (amr_fd.dbc)
PROTOCOLS = {1: _codec_v1, 2: codec_fd}


def protocol(version: int):
    """The codec module of protocol ``version`` (1: :mod:`.codec`, 2: :mod:`.codec_fd`); both
    have encode / decode / frame_id / signal_range / ... and the id constants under the same
    names. ValueError for another version."""
    try:
        return PROTOCOLS[version]
    except (KeyError, TypeError):
        raise ValueError(f"protocol version must be 1 (classic CAN) or 2 (CAN FD), got {version!r}") from None


__all__ = [
    "ALL_FAULTS", "FAULT_SIGNALS", "LATCHED_FAULTS", "WARNING_FAULTS", "Command", "EStop",
    "ErrorCode", "Fault", "Feedback", "Heartbeat", "Message", "NodeState", "PitchState",
    "ProtocolError", "Reset", "ResetAction", "Sync", "WheelFeedback",
    "CommandHigh", "FeedbackFD", "MessageFD", "Setpoint", "SyncCommand", "PROTOCOLS", "codec_fd", "protocol",
    "COMMAND_BASE", "DEFAULT_BITRATE", "DEFAULT_CONTROL_RATE_HZ", "ESTOP_ID", "ESTOP_REPEAT_S",
    "FEEDBACK_BASE", "HEARTBEAT_BASE", "HEARTBEAT_PERIOD_S", "MAX_NODES", "NODE_ID_MASK",
    "PROTOCOL_VERSION", "RESET_BASE", "SYNC_ID", "WHEEL_FEEDBACK_BASE", "database", "dbc_path", "records",
    "decode", "decode_dbc", "decode_raw", "encode", "encode_dbc", "fast_decoder", "fast_encoder", "frame_id", "frame_kind",
    "from_can_message", "message_name", "signal_range", "signal_scale", "to_can_message",
    "wrap_wheel_angle",
    "DEFAULT_SYNC_TIMEOUT_S", "DEFAULT_TIMEOUT_TICKS", "Actuators", "NodeStateMachine",
]
