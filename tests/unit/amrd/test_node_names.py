"""Node ids as the operator reads them (amrd.build.node_names): one helper for the daemon's IDLE warning
and amrctl's fault list, which write the same ranges."""
from __future__ import annotations

from hypothesis import given, strategies as st

from amrd.build.node_names import node_ranges, split_node_fault
from amrd.ctl.faults import group_faults
from amrd.runtime.bus_watch import describe


def test_ranges_of_sorted_distinct_ids():
    assert node_ranges([7, 1, 2, 3, 5, 8, 2]) == "1-3,5,7-8"
    assert node_ranges([4]) == "4" and node_ranges([]) == ""
    assert node_ranges([3, 1, 2, 5], ", ") == "1-3, 5"


def _expand(text: str) -> list[int]:
    out = []
    for part in filter(None, text.split(",")):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


@given(st.sets(st.integers(min_value=1, max_value=64)))
def test_ranges_name_every_id_once(ids):
    text = node_ranges(ids)
    assert _expand(text) == sorted(ids)
    assert all(int(b) > int(a) for a, _, b in (p.partition("-") for p in text.split(",") if "-" in p))


def test_node_fault_names_split_into_id_and_what():
    assert split_node_fault("node3_heartbeat") == (3, "heartbeat")
    assert split_node_fault("node12_faults:overcurrent") == (12, "faults:overcurrent")
    assert split_node_fault("can_bus_off") is None and split_node_fault("nodeX_heartbeat") is None


def test_the_daemon_and_amrctl_write_the_same_ranges():
    faults = [f"node{k}_heartbeat" for k in (1, 2, 3, 5)] + ["can_bus_off"]
    assert group_faults(faults) == ["node1-3,5: heartbeat", "can_bus_off"]
    assert describe(faults) == "nodes 1-3, 5: heartbeat; can_bus_off"
