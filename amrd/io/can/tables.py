"""The per-build constants of the CAN hot path (docs/performance.md): compiled encoders and decoders.

Owns: for protocol 1 the compiled encoder of every node's Command and of Sync; for protocol 2 the
SyncCommand / CommandHigh encoders with every node's slot signal names and the idle set-points of the
slots no node of the build uses; for both the receive table of this build's node frames (id ->
(kind, node index, payload length, compiled decoder, signal positions)) and the node frames of the
other node ids (counted as foreign without decoding). Built once; nothing here changes per tick.
"""
from __future__ import annotations

import firmware_protocol as fp

from amrd.io.can.rxcodec import COUNTER, fault_bits, lean_decoder


#: the receive table's message kinds (rx: id -> (kind, ...)): classic Feedback, classic WheelFeedback,
#: protocol 2's Feedback (joint and wheels in one frame), Heartbeat
FEEDBACK, WHEELS, FEEDBACK_WHEELS, HEARTBEAT = 0, 1, 2, 3


#: a Heartbeat's values in its lean decoder's output (amrd.io.can.rxcodec.HEARTBEAT): State, ErrorCode, ProtocolVersion
_HB = (0, 1, 2)
_P1 = fp.protocol(1)


class FastTables:
    """Encode / decode tables of one build. `tx_cmd`: per node (id, encoder) or None (general path;
    None as a whole on protocol 2); `tx_sync`, `tx_high`: (id, encoder) (tx_high None when no node id
    is above 8 or on protocol 1); `slot`: per node (0 SyncCommand / 1 CommandHigh, its signal names)
    or None; `rx`: id -> (kind, i, length, decoder, extra); `other_nodes`: id -> (kind, length).

    `rx`'s kind is FEEDBACK / WHEELS / FEEDBACK_WHEELS / HEARTBEAT, its decoder the frame's lean decoder
    (amrd.io.can.rxcodec: payload -> the values the link keeps, None out of range), its `extra` for the Feedback
    kinds ((bit in the fault-flag word, Fault bit), ...), the position of the wheel values in the decoder's
    output (None: no wheels), ((wheel k, slot), ...); for HEARTBEAT the positions of (State, ErrorCode, ProtocolVersion)."""

    def __init__(self, proto, fd: bool, node_ids: list, wheel_slots: list, n: int):
        node_index = {nid: i for i, nid in enumerate(node_ids)}
        self.tx_high = None
        self.slot = None
        self.idle_sync = self.idle_high = None
        if fd:
            self._fd(proto, node_ids, node_index, wheel_slots, n)
        else:
            self._classic(node_ids, node_index, wheel_slots, n)

    def _fd(self, proto, node_ids, node_index, wheel_slots, n) -> None:
        """Protocol 2: the SyncCommand (and CommandHigh) encoders with every node's slot signal names,
        the compiled Feedback / Heartbeat decoders of this build's nodes, the other node ids' frames."""
        p = proto
        self.tx_cmd = None
        self.tx_sync = p.fast_encoder("SyncCommand")
        self.tx_high = p.fast_encoder("CommandHigh") if any(k in p.HIGH_NODES for k in node_ids) else None
        # per node: (index of its frame: 0 SyncCommand / 1 CommandHigh, its slot's signal names)
        self.slot = []
        for nid in node_ids:
            try:
                fid, names = p.slot_signals(nid)
            except fp.ProtocolError:
                self.slot.append(None)  # a node id the protocol cannot command: stays idle
                continue
            self.slot.append((0 if fid == p.SYNC_ID else 1, names))
        idle = {}
        for k in p.SYNC_NODES + p.HIGH_NODES:
            for field, name in p.slot_signals(k)[1].items():
                idle[name] = False if field in ("Enable", "Lift") else 0.0
        self.idle_sync = {k: v for k, v in idle.items() if int(k.rsplit("_", 1)[1]) in p.SYNC_NODES}
        self.idle_high = {k: v for k, v in idle.items() if int(k.rsplit("_", 1)[1]) in p.HIGH_NODES}
        wheels_of = [[] for _ in range(n)]
        for k, (j, slot) in enumerate(wheel_slots):
            wheels_of[j].append((k, slot))
        self.rx = {}
        for i, nid in enumerate(node_ids):
            for kind in ("Feedback", "Heartbeat"):
                try:
                    fid = p.frame_id(kind, nid)
                except fp.ProtocolError:
                    continue
                length = p.fast_decoder(fid)[2]
                if kind == "Feedback":
                    self.rx[fid] = (FEEDBACK_WHEELS, i, length, lean_decoder(p, fid, "FeedbackWheels"),
                                    (fault_bits(p, fid), COUNTER + 1, tuple(wheels_of[i])))
                else:
                    self.rx[fid] = (HEARTBEAT, i, length, lean_decoder(p, fid, "Heartbeat"), _HB)
        self.other_nodes = {}
        for nid in range(1, p.MAX_NODES + 1):
            if nid in node_index:
                continue
            for kind in ("Feedback", "Heartbeat"):
                fid = p.frame_id(kind, nid)
                self.other_nodes[fid] = (kind, p.fast_decoder(fid)[2])

    def _classic(self, node_ids, node_index, wheel_slots, n) -> None:
        """Protocol 1: the compiled encoder of every
        node's Command and of Sync, and for every Feedback / WheelFeedback / Heartbeat id of this
        build's nodes (node index, payload length, signal positions, compiled decoder). Frames with
        any other id take the general path (from_can_message), so foreign, unknown and malformed
        frames are counted and reported there by their own rules."""
        self.tx_cmd = []
        for nid in node_ids:
            try:
                self.tx_cmd.append(fp.fast_encoder("Command", nid))
            except fp.ProtocolError:
                self.tx_cmd.append(None)  # a node id the protocol has no Command for: general path
        self.tx_sync = fp.fast_encoder("Sync")
        wheels_of = [[] for _ in range(n)]
        for k, (j, slot) in enumerate(wheel_slots):
            wheels_of[j].append((k, slot))
        self.rx = {}
        for i, nid in enumerate(node_ids):
            for base, kind in ((fp.FEEDBACK_BASE, "Feedback"), (fp.WHEEL_FEEDBACK_BASE, "WheelFeedback"),
                               (fp.HEARTBEAT_BASE, "Heartbeat")):
                try:
                    fid = fp.frame_id(kind, nid)
                except fp.ProtocolError:
                    continue
                length = fp.fast_decoder(fid)[2]
                if kind == "Feedback":
                    self.rx[fid] = (FEEDBACK, i, length, lean_decoder(_P1, fid, kind), (fault_bits(_P1, fid), None, ()))
                elif kind == "WheelFeedback":
                    self.rx[fid] = (WHEELS, i, length, lean_decoder(_P1, fid, kind), ((), 0, tuple(wheels_of[i])))
                else:
                    self.rx[fid] = (HEARTBEAT, i, length, lean_decoder(_P1, fid, kind), _HB)
        # node frames of node ids not in this build (another robot's nodes, a flood): id -> (kind, length),
        # counted as foreign without decoding
        self.other_nodes = {}
        for nid in range(1, fp.MAX_NODES + 1):
            if nid in node_index:
                continue
            for kind in ("Feedback", "WheelFeedback", "Heartbeat"):
                try:
                    fid = fp.frame_id(kind, nid)
                except fp.ProtocolError:
                    continue
                self.other_nodes[fid] = (kind, fp.fast_decoder(fid)[2])
