"""While the robot waits in IDLE, what the bus says about its nodes: a throttled warning naming the nodes
that are silent or faulted, and a notice when they all answer again. Pure: (watch state, inputs) ->
(next watch state, the event or None); the daemon publishes the event (kind 'can_nodes', a warning in
the journal), so an operator learns at boot, not at `start`, that the nodes do not answer.

    w = BusWatch()
    w, ev = idle_warning(w, state, faults, now)   # ev: (msg, detail) or None

A fault set is repeated every `interval_s` while it lasts (default REPEAT_S); a change of the set is
told at once, at most once per MIN_GAP_S.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from amrd.build.node_names import node_ranges, split_node_fault
from amrd.runtime.machine import IDLE

REPEAT_S = 10.0  # the same fault set is repeated this often [s]
MIN_GAP_S = 1.0  # a changed fault set is told at most this often [s]


@dataclass(frozen=True)
class BusWatch:
    last_t: float = -math.inf  # when the last warning was published [s, the daemon's clock]
    told: tuple = ()  # the fault set it named (() = nothing outstanding)


def group(faults) -> tuple[dict, list]:
    """Fault names -> ({node id: [what, ...]}, [bus-level faults]): 'node3_heartbeat' -> {3: ['heartbeat']}."""
    nodes: dict[int, list] = {}
    bus = []
    for f in faults:
        node = split_node_fault(f)
        if node:
            nodes.setdefault(node[0], []).append(node[1])
        else:
            bus.append(str(f))
    return nodes, bus


def describe(faults) -> str:
    """'nodes 1-8: heartbeat, feedback; can_bus_off' (nodes with the same faults together)."""
    nodes, bus = group(faults)
    by_what: dict[tuple, list] = {}
    for nid, what in nodes.items():
        by_what.setdefault(tuple(what), []).append(nid)
    parts = [f"node{'s' if len(ids) > 1 else ''} {node_ranges(ids, ', ')}: {', '.join(what)}" for what, ids in by_what.items()]
    return "; ".join(parts + [_bus_text(b) for b in bus])


def _bus_text(fault: str) -> str:
    """'can_bus_silent:can1' -> 'no node answers on can1 (can_bus_silent)'; other bus faults as named."""
    name, _, chan = fault.partition(":")
    if name == "can_bus_silent":
        return f"no node answers on {chan or 'the bus'} ({fault})"
    return fault


def idle_warning(w: BusWatch, state: str, faults, now: float, interval_s: float = REPEAT_S
                 ) -> tuple[BusWatch, tuple | None]:
    """The event to publish this tick, if any: (msg, detail) naming the faults while IDLE (see module doc)."""
    faults = tuple(faults)
    if state != IDLE:
        return (BusWatch() if w.told else w), None  # another state names its own faults (FAULT, refusals)
    if not faults:
        if not w.told:
            return w, None
        return BusWatch(now, ()), ("every node answers again", {"faults": [], "nodes": []})
    changed = faults != w.told
    due = now - w.last_t >= interval_s or (changed and now - w.last_t >= MIN_GAP_S)
    if not due:
        return w, None
    nodes, _ = group(faults)
    msg = f"IDLE with {describe(faults)}: start would be refused; check power and wiring (amrctl nodes)"
    return BusWatch(now, faults), (msg, {"faults": list(faults), "nodes": sorted(nodes)})


__all__ = ["BusWatch", "REPEAT_S", "MIN_GAP_S", "group", "describe", "idle_warning"]
