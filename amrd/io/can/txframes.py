"""One tick's set-point frames as bytes: every frame of the tick packed at once from the set-point pipeline's
arrays (amrd.io.can.setpoints.NodeSetpoints), for both protocols.

The frames of a tick, in wire order: protocol 1, one Command per node in axis order, then the Sync; protocol 2
(CAN FD), CommandHigh when a node id is above 8, then the SyncCommand (the Sync with nodes 1..8), each node's
set-points in its slot and every other slot idle (0, disabled). Their layouts come from the protocol's DBC
(`proto.database()`: every signal's start bit, length, scale and offset), so the packer holds no layout of its
own: per tick it gathers every signal's physical value from one source vector (yaw, wheel slots, lift, enable,
the Command counter, the tick), scales them (raw = round((value - offset) / scale), the generated
encoders' and cantools' arithmetic for a value in range: the pipeline has clamped every set-point into its DBC
range), spreads their bits (two's complement, cut to their width) into the frames' payload bits, ~15 numpy operations
whatever the number of nodes. Payloads are the bytes firmware_protocol's encoders give (tests: the packer
against `proto.encode` of the same messages, and the bytes on every kind of bus against python-can's send).

A node the protocol has no frame for (a classic node id without a Command) is not packed: `order` names it,
and the sender takes the general path for it (fp.Command -> ProtocolError, counted as an encode error).
"""
from __future__ import annotations

import firmware_protocol as fp
import numpy as np


class TickFrames:
    """The packer of one build. `order`: the tick's frames in wire order, each (arbitration id, start, end) in
    the packed payload, or (None, node index, None) for a node only the general path can try; the last one is the
    Sync (protocol 1) / SyncCommand (protocol 2)."""

    def __init__(self, proto, fd: bool, node_ids: list, commandable: list):
        """`commandable[i]`: protocol 1, node i has a Command frame; protocol 2, node i has a slot."""
        n = len(node_ids)
        self.n = n
        # the source vector of a tick: yaw (n) | wheel slots (2n) | lift (n) | enable | Command counter | tick16 |
        # tick16 & 0xFF | 0 (idle slots)
        self._yaw, self._wheel, self._lift, self._en = 0, n, 3 * n, 4 * n
        self._cnt, self._tick = 4 * n + 1, 4 * n + 2
        self._zero = 4 * n + 4
        self._src = np.zeros(4 * n + 5)
        db = proto.database()
        frames = []  # (arbitration id, DBC message, {signal name: source index})
        order = []
        if fd:
            p = proto
            slot_of = {}
            for i, nid in enumerate(node_ids):
                if commandable[i]:
                    slot_of[nid] = i
            kinds = (["CommandHigh"] if any(k in p.HIGH_NODES for k in node_ids) else []) + ["SyncCommand"]
            for kind in kinds:
                fid = p.frame_id(kind)
                src = {"Tick": self._tick, "Counter": self._tick + 1}
                for k in (p.HIGH_NODES if kind == "CommandHigh" else p.SYNC_NODES):
                    i = slot_of.get(k)
                    for field, name in p.slot_signals(k)[1].items():
                        src[name] = self._zero if i is None else self._field(field, i)
                frames.append((fid, db.get_message_by_frame_id(fid), src))
        else:
            for i, nid in enumerate(node_ids):
                if not commandable[i]:
                    frames.append((None, i, None))
                    continue
                fid = fp.frame_id("Command", nid)
                src = {f: self._field(f, i) for f in ("YawRate", "WheelRate0", "WheelRate1", "Enable", "Lift")}
                src["Counter"] = self._cnt
                frames.append((fid, db.get_message_by_frame_id(fid), src))
            fid = fp.frame_id("Sync")
            frames.append((fid, db.get_message_by_frame_id(fid), {"Tick": self._tick}))
        gather, scale, offset = [], [], []
        p_sig, p_rs, p_mask, p_ls, p_byte = [], [], [], [], []  # per (signal, payload byte it touches)
        at = 0  # payload bytes so far
        for fid, m, src in frames:
            if fid is None:
                order.append((None, m, None))
                continue
            for s in m.signals:
                if s.byte_order != "little_endian":  # pragma: no cover - the DBCs have only little-endian signals
                    raise ValueError(f"{m.name}.{s.name}: only little-endian signals can be packed")
                j = len(gather)
                gather.append(src[s.name])
                scale.append(float(s.scale))
                offset.append(float(s.offset))
                b = s.start
                while b < s.start + s.length:  # the signal's bits b.. in payload byte b // 8
                    k = min(s.start + s.length, (b // 8 + 1) * 8) - b
                    p_sig.append(j)
                    p_rs.append(b - s.start)
                    p_mask.append((1 << k) - 1)
                    p_ls.append(b % 8)
                    p_byte.append(at + b // 8)
                    b += k
            order.append((fid, at, at + m.length))
            at += m.length
        # per piece: its signal's source, scale and offset (the scaling is done piece by piece: one gather less)
        self._p_src = np.asarray([gather[j] for j in p_sig], dtype=np.intp)
        self._p_scale = np.asarray([scale[j] for j in p_sig])
        self._p_offset = np.asarray([offset[j] for j in p_sig]) if any(offset) else None
        self._p_rs = np.asarray(p_rs, dtype=np.int64)
        self._p_mask = np.asarray(p_mask, dtype=np.int64)
        self._p_ls = np.asarray(p_ls, dtype=np.int64)
        self._p_byte = np.asarray(p_byte, dtype=np.intp)
        self.order = tuple(order)
        self.size = at
        self._fd = fd

    def _field(self, field: str, i: int) -> int:
        """The source index of node i's set-point `field`."""
        if field == "YawRate":
            return self._yaw + i
        if field in ("WheelRate0", "WheelRate1"):
            return self._wheel + 2 * i + (field == "WheelRate1")
        if field == "Lift":
            return self._lift + i
        if field == "Enable":
            return self._en
        raise ValueError(f"no set-point field {field!r}")  # pragma: no cover

    def pack(self, sp, counter: int, tick: int) -> bytes:
        """The payloads of every frame of the tick, back to back (slice them by `order`). `sp`: the pipeline's
        NodeSetpoints (values in their DBC ranges); `counter`: the Command counter of every node (protocol 1)."""
        src = self._src
        n = self.n
        src[:3 * n] = sp.flat
        src[3 * n:4 * n] = sp.lift
        t16 = tick & 0xFFFF
        src[4 * n] = sp.enable
        src[4 * n + 1] = counter
        src[4 * n + 2] = t16
        src[4 * n + 3] = t16 & 0xFF
        v = src[self._p_src]
        if self._p_offset is not None:
            v -= self._p_offset
        v /= self._p_scale
        np.rint(v, out=v)
        r = v.astype(np.int64)
        # each signal's bits as pieces of the payload bytes they fall in (a negative raw value's two's complement:
        # the shift is arithmetic and a piece never reaches past the signal's width); pieces of one byte never
        # overlap, so their sum is the byte (bincount: exact, its float sums stay below 256)
        r >>= self._p_rs
        r &= self._p_mask
        r <<= self._p_ls
        return np.bincount(self._p_byte, weights=r, minlength=self.size).astype(np.uint8).tobytes()
