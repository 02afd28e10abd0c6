"""One tick's set-point frames as bytes: every frame of the tick packed by one generated function from the
set-point pipeline's values (amrd.io.can.setpoints.NodeSetpoints), for both protocols.

The frames of a tick, in wire order: protocol 1, one Command per node in axis order, then the Sync; protocol 2
(CAN FD), CommandHigh when a node id is above 8, then the SyncCommand (the Sync with nodes 1..8), each node's
set-points in its slot and every other slot idle (0, disabled). Their layouts are the codecs' compiled DBC
(`proto.layout_of`: every signal's start bit, length, scale and offset), so the packer holds no layout of its
own: at construction it generates straight-line code for the build's frames from firmware_protocol.packing's
expressions (the nodes' Feedback packer is built from the same), each frame one little-endian integer of its
signals' raw values, raw = round((value - offset) / scale) in two's complement cut to the signal's width:
cantools' and the codecs' integer for every value (the pipeline has clamped every set-point into its DBC range,
so no range check is left to make). No loop, no dictionary of signal names, no numpy call per tick: the write
phase runs after 10 ms of other work at 100 Hz, with cold caches, where every extra call costs. Payloads are the
bytes firmware_protocol's encoders give (tests: the packer against `proto.encode` of the same messages, and the bytes
on every kind of bus against python-can's send).

A node the protocol has no frame for (a classic node id without a Command) is not packed: `order` names it,
and the sender takes the general path for it (fp.Command -> ProtocolError, counted as an encode error).
"""
from __future__ import annotations

import firmware_protocol as fp
from firmware_protocol.packing import frame_bytes, placed, raw_value


class TickFrames:
    """The packer of one build. `order`: the tick's frames in wire order, each (arbitration id, index in what
    pack() returns), or (None, node index) for a node only the general path can try; the last one is the Sync
    (protocol 1) / SyncCommand (protocol 2). `plain`: no node takes the general path (pack() is the whole tick)."""

    def __init__(self, proto, fd: bool, node_ids: list, commandable: list):
        """`commandable[i]`: protocol 1, node i has a Command frame; protocol 2, node i has a slot."""
        n = len(node_ids)
        self.n = n
        # the source vector of a tick: yaw (n) | wheel slots (2n) | lift (n) | enable | Command counter | tick16 |
        # tick16 & 0xFF | 0 (idle slots)
        self._yaw, self._wheel, self._lift, self._en = 0, n, 3 * n, 4 * n
        self._cnt, self._tick = 4 * n + 1, 4 * n + 2
        self._zero = 4 * n + 4
        frames = []  # (arbitration id, its layout (firmware_protocol.layout.Layout), {signal name: source index})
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
                frames.append((fid, p.layout_of(fid), src))
        else:
            for i, nid in enumerate(node_ids):
                if not commandable[i]:
                    frames.append((None, i, None))
                    continue
                fid = fp.frame_id("Command", nid)
                src = {f: self._field(f, i) for f in ("YawRate", "WheelRate0", "WheelRate1", "Enable", "Lift")}
                src["Counter"] = self._cnt
                frames.append((fid, proto.layout_of(fid), src))
            fid = fp.frame_id("Sync")
            frames.append((fid, proto.layout_of(fid), {"Tick": self._tick}))
        # the tick's frames as one generated function (as firmware_protocol's own encoders are generated from the
        # DBC): straight-line code, each frame one little-endian integer of its signals' raw values
        names = {self._tick: "t16", self._tick + 1: "(t16 & 255)", self._cnt: "cnt", self._en: "en"}
        body, outs = [], []
        for fid, lay, src in frames:
            if fid is None:
                order.append((None, lay))
                continue
            terms = []
            for s in lay.sigs:
                j = src[s.name]
                if j == self._zero:
                    continue  # an idle slot: raw 0
                if j < self._lift:  # a set-point: its raw value, two's complement
                    terms.append(placed(s, raw_value(s, f"f[{j}]")))
                elif j < self._en:
                    terms.append(placed(s, f"lift[{j - self._lift}]"))
                else:
                    terms.append(placed(s, names[j]))
            k = len(outs)
            body.append(f"    b{k} = {frame_bytes(terms, lay.length)}")
            outs.append(f"({fid}, b{k})")
            order.append((fid, k))
        code = "def pack(f, lift, en, cnt, t16):\n" + "\n".join(body) + f"\n    return ({', '.join(outs)},)\n"
        env: dict = {}
        exec(code, env)  # noqa: S102 - DBC-derived
        self._pack = env["pack"]
        self.code = code
        self.order = tuple(order)
        self.plain = all(fid is not None for fid, _ in order)  # every frame packed (no general path)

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

    def pack(self, sp, counter: int, tick: int) -> tuple:
        """The packed frames of the tick, (arbitration id, payload) in wire order (`order` indexes them). `sp`: the
        pipeline's NodeSetpoints (values in their DBC ranges); `counter`: the Command counter of every node
        (protocol 1)."""
        return self._pack(sp.flat, sp.lift, sp.enable, counter, tick & 0xFFFF)
