/**
 * @file amr_fd_protocol.h
 * AMR segment CAN protocol (version 2, CAN FD): ids, states, fault bits, error codes, timing.
 * Generated from amr_fd.dbc by `python -m firmware_protocol.gen_c`; do not edit.
 * The reference node behaviour is firmware_protocol.NodeStateMachine (Python);
 * see firmware_protocol/README.md.
 */
#ifndef AMR_FD_PROTOCOL_H
#define AMR_FD_PROTOCOL_H

#include "amr_fd.h"

#define AMR_FD_PROTOCOL_VERSION (2u)
#define AMR_FD_BITRATE (1000000u)
#define AMR_FD_DATA_BITRATE (5000000u) /* CAN FD data phase (bit-rate switching) */
#define AMR_FD_DEFAULT_CONTROL_RATE_HZ (500u)
#define AMR_FD_MAX_NODES (16u)
#define AMR_FD_NODE_ID_MASK (0x1fu)
/** Bus id of a per-node message: AMR_FD_FRAME_ID(AMR_FD_FEEDBACK_FRAME_ID, 3) == 0x183. */
#define AMR_FD_FRAME_ID(base, node_id) ((uint32_t)(base) | ((uint32_t)(node_id) & AMR_FD_NODE_ID_MASK))
#define AMR_FD_NODE_OF(frame_id) ((uint8_t)((frame_id) & AMR_FD_NODE_ID_MASK))
#define AMR_FD_BASE_OF(frame_id) ((uint32_t)(frame_id) & ~(uint32_t)AMR_FD_NODE_ID_MASK)
#define AMR_FD_RESET_ALL_NODES (0u)
/* Set-point slots: node k's slot is in SyncCommand for k <= AMR_FD_SYNC_SLOTS, else in CommandHigh (slot k - AMR_FD_SYNC_SLOTS). */
#define AMR_FD_SYNC_SLOTS (8u)

#define AMR_FD_HEARTBEAT_PERIOD_MS (100u)
#define AMR_FD_ESTOP_REPEAT_MS (100u)
#define AMR_FD_DEFAULT_TIMEOUT_TICKS (5u)
#define AMR_FD_DEFAULT_SYNC_TIMEOUT_MS (100u)

/* Node states (Heartbeat.State). */
#define AMR_FD_STATE_BOOT (0u)
#define AMR_FD_STATE_PRE_OPERATIONAL (1u)
#define AMR_FD_STATE_OPERATIONAL (2u)
#define AMR_FD_STATE_FAULT (3u)
#define AMR_FD_STATE_ESTOP (4u)

/* Pitch joint states (Feedback.Pitch). */
#define AMR_FD_PITCH_GROUNDED (0u)
#define AMR_FD_PITCH_LIFTING (1u)
#define AMR_FD_PITCH_LIFTED (2u)
#define AMR_FD_PITCH_GROUNDING (3u)

/* Reset actions (Reset.Action). */
#define AMR_FD_RESET_CLEAR_FAULTS (1u)
#define AMR_FD_RESET_REBOOT (2u)

/* Fault bits: bit i of the 16-bit fault word = Feedback signal Fault* at start bit 32+i. */
#define AMR_FD_FAULT_COMMAND_TIMEOUT (0x0001u) /* FaultCommandTimeout */
#define AMR_FD_FAULT_COUNTER_GAP (0x0002u) /* FaultCounterGap */
#define AMR_FD_FAULT_RANGE (0x0004u) /* FaultRange */
#define AMR_FD_FAULT_ESTOP (0x0008u) /* FaultEStop */
#define AMR_FD_FAULT_OVERCURRENT (0x0010u) /* FaultOvercurrent */
#define AMR_FD_FAULT_ENCODER (0x0020u) /* FaultEncoder */
#define AMR_FD_FAULT_OVERTEMPERATURE (0x0040u) /* FaultOvertemperature */
#define AMR_FD_FAULT_UNDERVOLTAGE (0x0080u) /* FaultUndervoltage */
#define AMR_FD_FAULT_PITCH_STALL (0x0100u) /* FaultPitchStall */
#define AMR_FD_FAULT_SYNC_GAP (0x0200u) /* FaultSyncGap */
#define AMR_FD_FAULT_BAD_FRAME (0x0400u) /* FaultBadFrame */
#define AMR_FD_FAULTS_LATCHED (0x01f9u)
#define AMR_FD_FAULTS_WARNING (0x0606u)

/* Error codes (Heartbeat.ErrorCode). */
#define AMR_FD_ERROR_NONE (0u)
#define AMR_FD_ERROR_COMMAND_TIMEOUT (1u)
#define AMR_FD_ERROR_SYNC_TIMEOUT (2u)
#define AMR_FD_ERROR_COUNTER_GAP (3u)
#define AMR_FD_ERROR_COUNTER_REPEAT (4u)
#define AMR_FD_ERROR_YAW_RATE_RANGE (5u)
#define AMR_FD_ERROR_WHEEL_RATE_RANGE (6u)
#define AMR_FD_ERROR_WHEEL_NOT_FITTED (7u)
#define AMR_FD_ERROR_BAD_LENGTH (8u)
#define AMR_FD_ERROR_BAD_VALUE (9u)
#define AMR_FD_ERROR_ESTOP (10u)
#define AMR_FD_ERROR_RESET_REFUSED (11u)
#define AMR_FD_ERROR_SYNC_GAP (12u)
#define AMR_FD_ERROR_OVERCURRENT (13u)
#define AMR_FD_ERROR_ENCODER (14u)
#define AMR_FD_ERROR_OVERTEMPERATURE (15u)
#define AMR_FD_ERROR_UNDERVOLTAGE (16u)
#define AMR_FD_ERROR_PITCH_STALL (17u)
#define AMR_FD_ERROR_ENABLE_EDGE_REQUIRED (18u)

#endif /* AMR_FD_PROTOCOL_H */
