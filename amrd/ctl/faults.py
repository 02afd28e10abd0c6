"""Fault names as an operator reads them: the per-node names (`node<K>_<what>`) of nodes that share the
same faults grouped into one entry, e.g. 16 names of 8 silent nodes -> "node1-8: heartbeat, feedback".
Pure; the raw list stays in `status --json` and the telemetry."""
from __future__ import annotations

from amrd.build.node_names import node_ranges, split_node_fault

__all__ = ["group_faults", "node_ranges"]


def group_faults(names) -> list[str]:
    """The fault names with the node faults grouped: nodes with the same set of faults form one entry
    "node<ranges>: what, what" at the place of the group's first name; other names stay as they are."""
    per_node: dict[int, list[str]] = {}
    order: list = []  # a non-node name, or ("node", K) at the first name of node K
    for name in map(str, names):
        node = split_node_fault(name)
        if not node:
            order.append(name)
            continue
        k, what = node
        if k not in per_node:
            per_node[k] = []
            order.append(("node", k))
        if what not in per_node[k]:
            per_node[k].append(what)
    groups: dict[tuple, list[int]] = {}
    for k, what in per_node.items():
        groups.setdefault(tuple(what), []).append(k)
    out, done = [], set()
    for item in order:
        if isinstance(item, str):
            out.append(item)
            continue
        what = tuple(per_node[item[1]])
        if what in done:
            continue
        done.add(what)
        ks = groups[what]
        out.append(f"node{node_ranges(ks)}: {', '.join(what)}")
    return out
