"""Node ids as the operator reads them, shared by the daemon's IDLE warning (amrd.runtime.bus_watch) and
amrctl's fault list (amrd.ctl.faults): the per-node fault names `node<K>_<what>` split into (K, what), and
sorted ids written as ranges, [1, 2, 3, 5, 7, 8] -> "1-3,5,7-8". Pure."""
from __future__ import annotations

import re

NODE_FAULT = re.compile(r"^node(\d+)_(.+)$")


def split_node_fault(name) -> tuple[int, str] | None:
    """'node3_heartbeat' -> (3, 'heartbeat'); None for a name that is not a node's ('can_bus_off')."""
    m = NODE_FAULT.match(str(name))
    return (int(m.group(1)), m.group(2)) if m else None


def node_ranges(ids, sep: str = ",") -> str:
    """Sorted distinct node ids as ranges joined by `sep`: [1, 2, 3, 5, 7, 8] -> "1-3,5,7-8"."""
    ids = sorted(set(ids))
    out: list[str] = []
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        out.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return sep.join(out)


__all__ = ["NODE_FAULT", "split_node_fault", "node_ranges"]
