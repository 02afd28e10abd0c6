/**
 * @file amr_protocol.h
 * AMR segment CAN protocol: ids, states, fault bits, error codes, timing.
 * Generated from amr.dbc by `python -m firmware_protocol.gen_c`; do not edit.
 * The reference node behaviour is firmware_protocol.NodeStateMachine (Python);
 * see firmware_protocol/README.md.
 */
#ifndef AMR_PROTOCOL_H
#define AMR_PROTOCOL_H

#include "amr.h"

#define AMR_PROTOCOL_VERSION (1u)
#define AMR_BITRATE (1000000u)
#define AMR_DEFAULT_CONTROL_RATE_HZ (100u)
#define AMR_MAX_NODES (15u)
#define AMR_NODE_ID_MASK (0x0fu)
/** Bus id of a per-node message: AMR_FRAME_ID(AMR_FEEDBACK_FRAME_ID, 3) == 0x183. */
#define AMR_FRAME_ID(base, node_id) ((uint32_t)(base) | ((uint32_t)(node_id) & AMR_NODE_ID_MASK))
#define AMR_NODE_OF(frame_id) ((uint8_t)((frame_id) & AMR_NODE_ID_MASK))
#define AMR_BASE_OF(frame_id) ((uint32_t)(frame_id) & ~(uint32_t)AMR_NODE_ID_MASK)
#define AMR_RESET_ALL_NODES (0u)

#define AMR_HEARTBEAT_PERIOD_MS (100u)
#define AMR_ESTOP_REPEAT_MS (100u)
#define AMR_DEFAULT_TIMEOUT_TICKS (5u)
#define AMR_DEFAULT_SYNC_TIMEOUT_MS (100u)

/* Node states (Heartbeat.State). */
#define AMR_STATE_BOOT (0u)
#define AMR_STATE_PRE_OPERATIONAL (1u)
#define AMR_STATE_OPERATIONAL (2u)
#define AMR_STATE_FAULT (3u)
#define AMR_STATE_ESTOP (4u)

/* Pitch joint states (Feedback.Pitch). */
#define AMR_PITCH_GROUNDED (0u)
#define AMR_PITCH_LIFTING (1u)
#define AMR_PITCH_LIFTED (2u)
#define AMR_PITCH_GROUNDING (3u)

/* Reset actions (Reset.Action). */
#define AMR_RESET_CLEAR_FAULTS (1u)
#define AMR_RESET_REBOOT (2u)

/* Fault bits: bit i of the 16-bit fault word = Feedback signal Fault* at start bit 32+i. */
#define AMR_FAULT_COMMAND_TIMEOUT (0x0001u) /* FaultCommandTimeout */
#define AMR_FAULT_COUNTER_GAP (0x0002u) /* FaultCounterGap */
#define AMR_FAULT_RANGE (0x0004u) /* FaultRange */
#define AMR_FAULT_ESTOP (0x0008u) /* FaultEStop */
#define AMR_FAULT_OVERCURRENT (0x0010u) /* FaultOvercurrent */
#define AMR_FAULT_ENCODER (0x0020u) /* FaultEncoder */
#define AMR_FAULT_OVERTEMPERATURE (0x0040u) /* FaultOvertemperature */
#define AMR_FAULT_UNDERVOLTAGE (0x0080u) /* FaultUndervoltage */
#define AMR_FAULT_PITCH_STALL (0x0100u) /* FaultPitchStall */
#define AMR_FAULT_SYNC_GAP (0x0200u) /* FaultSyncGap */
#define AMR_FAULT_BAD_FRAME (0x0400u) /* FaultBadFrame */
#define AMR_FAULTS_LATCHED (0x01f9u)
#define AMR_FAULTS_WARNING (0x0606u)

/* Error codes (Heartbeat.ErrorCode). */
#define AMR_ERROR_NONE (0u)
#define AMR_ERROR_COMMAND_TIMEOUT (1u)
#define AMR_ERROR_SYNC_TIMEOUT (2u)
#define AMR_ERROR_COUNTER_GAP (3u)
#define AMR_ERROR_COUNTER_REPEAT (4u)
#define AMR_ERROR_YAW_RATE_RANGE (5u)
#define AMR_ERROR_WHEEL_RATE_RANGE (6u)
#define AMR_ERROR_WHEEL_NOT_FITTED (7u)
#define AMR_ERROR_BAD_LENGTH (8u)
#define AMR_ERROR_BAD_VALUE (9u)
#define AMR_ERROR_ESTOP (10u)
#define AMR_ERROR_RESET_REFUSED (11u)
#define AMR_ERROR_SYNC_GAP (12u)
#define AMR_ERROR_OVERCURRENT (13u)
#define AMR_ERROR_ENCODER (14u)
#define AMR_ERROR_OVERTEMPERATURE (15u)
#define AMR_ERROR_UNDERVOLTAGE (16u)
#define AMR_ERROR_PITCH_STALL (17u)
#define AMR_ERROR_ENABLE_EDGE_REQUIRED (18u)

#endif /* AMR_PROTOCOL_H */
