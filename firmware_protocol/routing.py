"""Which frame goes on which bus of a robot wired on several CAN buses.

One source of truth for the wiring: amrd's MultiBus (amrd/io/can/multi.py) sends every frame on the
buses this module names, and :mod:`.busload` counts on each bus exactly those frames.

A robot's buses are given as groups of node ids (``[{1..8}, {9..16}]``). The rules, by message kind:

* a per-node frame (Command_k, Feedback_k, WheelFeedback_k, Heartbeat_k, Reset_k): the bus of node k
  (none when no bus has node k);
* CommandHigh (protocol 2, the set-points of nodes 9..16): the buses with a node among
  ``codec_fd.HIGH_NODES``;
* every other frame, broadcast: Sync, SyncCommand (it is the Sync of every node, whatever slots it
  fills), EStop, Reset_All, and an id neither protocol defines (a tool's raw frame, an error frame):
  every bus.
"""
from __future__ import annotations

from collections.abc import Collection, Sequence

from . import codec_fd

#: kinds whose frame carries only slots of these nodes (sent where one of them is)
SLOT_ONLY = {"CommandHigh": frozenset(codec_fd.HIGH_NODES)}


def buses_for(kind: str | None, node: int | None, groups: Sequence[Collection[int]]) -> tuple[int, ...]:
    """Indices (into `groups`) of the buses that carry a frame of `kind` for `node` (None / 0: a
    broadcast frame; kind None: an id outside the protocol)."""
    if node:
        return tuple(i for i, g in enumerate(groups) if node in g)
    slots = SLOT_ONLY.get(kind)
    if slots is not None:
        return tuple(i for i, g in enumerate(groups) if slots.intersection(g))
    return tuple(range(len(groups)))


class Router:
    """The routing of one protocol (a codec module, :func:`firmware_protocol.protocol`) over `groups`
    of node ids, compiled for the send path: `route(arbitration_id)` -> bus indices."""

    def __init__(self, proto, groups: Sequence[Collection[int]]):
        self.proto = proto
        self.groups = tuple(frozenset(int(k) for k in g) for g in groups)
        self.every = tuple(range(len(self.groups)))
        self._table: dict[int, tuple[int, ...]] = {}
        for m in proto.records().messages:
            kind, node = proto.frame_kind(m.frame_id)
            self._table[m.frame_id] = buses_for(kind, node, self.groups)

    def route(self, arbitration_id: int) -> tuple[int, ...]:
        """The buses of a frame with this (11-bit) id; an id the protocol does not define: every bus."""
        return self._table.get(arbitration_id, self.every)

    def bus_of_node(self, node: int) -> int | None:
        """The bus index of `node`, or None."""
        for i, g in enumerate(self.groups):
            if node in g:
                return i
        return None
