"""The cross-field checks of a build: what the schema (one field at a time) cannot see. Each problem names
its key path, the value and what was expected, as the schema's do. Pure: (validated document) -> (problems,
derived values)."""
from __future__ import annotations

import numpy as np

from amrd.build.calibration import length_problems
from amrd.build.schema import short


def default_reduced(n: int) -> tuple[tuple[int, ...], ...]:
    """docs/design.md §Modes: all grounded, and each pair of adjacent axes lifted (0-based)."""
    return ((),) + tuple((i, i + 1) for i in range(n - 1))


def bus_problems(v: dict, n: int) -> list[tuple[str, str]]:
    """can.buses: every node id of the build (calibration.node_ids, else can.node_ids, else 1..n) on
    exactly one bus, no empty bus, one bus per channel."""
    buses = v["can"]["buses"]
    if buses is None:
        return []
    out = []
    cal = v["calibration"] or {}
    ids = cal.get("node_ids") or v["can"]["node_ids"] or list(range(1, n + 1))
    src = "calibration.node_ids" if cal.get("node_ids") else "can.node_ids" if v["can"]["node_ids"] else f"default 1..{n}"
    if not buses:
        return [("can.buses", "got []: list at least one bus, or null for one bus on can.channel")]
    where: dict[int, int] = {}
    chans: dict[str, int] = {}
    for i, bus in enumerate(buses):
        ch, nodes = bus["channel"], bus["nodes"]
        if ch in chans:
            out.append((f"can.buses[{i}].channel", f"got {short(ch)}, also the channel of can.buses[{chans[ch]}]: "
                                                   f"each bus needs its own channel"))
        chans.setdefault(ch, i)
        if not nodes:
            out.append((f"can.buses[{i}].nodes", f"got []: bus {short(ch)} needs at least one node, or drop it"))
        for k in nodes:
            if k in where:
                out.append((f"can.buses[{i}].nodes", f"node {k} is also on can.buses[{where[k]}]: a node is wired "
                                                     f"to one bus"))
                continue
            where[k] = i
            if k not in ids:
                out.append((f"can.buses[{i}].nodes", f"node {k} is not a node of this build ({src}: {short(list(ids))})"))
    none = [k for k in ids if k not in where]
    if none:
        what = f"nodes {short(none)} are" if len(none) > 1 else f"node {none[0]} is"
        out.append(("can.buses", f"{what} on no bus ({src}): add {'them' if len(none) > 1 else 'it'} to one "
                                 f"bus's nodes"))
    return out


def cross_problems(v: dict) -> tuple[list[tuple[str, str]], np.ndarray, tuple[tuple[int, ...], ...]]:
    """Problems of the validated document `v` across its fields, with the per-segment masses `seg` (n,)
    and the reduced modes (0-based lifted axes per mode) the build is made of."""
    n = v["geometry"]["n"]
    problems = wheel_problems(v, n)
    seg = segment_masses(v, n, problems)
    reduced = reduced_modes(v, n, problems)
    problems += node_problems(v, n)
    problems += bus_problems(v, n)
    problems += length_problems(v["calibration"], n, len(v["geometry"]["active_wheels"]))
    problems += service_problems(v, n)
    return problems, seg, reduced


def wheel_problems(v: dict, n: int) -> list[tuple[str, str]]:
    """geometry.active_wheels: axes 1..n, at most two wheels per axis, listed in axis order."""
    problems = []
    axes = [w["axis"] for w in v["geometry"]["active_wheels"]]
    for k, a in enumerate(axes):
        if a > n:
            problems.append((f"geometry.active_wheels[{k}].axis", f"got {a}, expected an axis 1..{n} (geometry.n = {n})"))
    for a in set(axes):
        if axes.count(a) > 2:
            problems.append(("geometry.active_wheels", f"axis {a} has {axes.count(a)} active wheels, expected at most 2"))
    if axes != sorted(axes):
        problems.append(("geometry.active_wheels", f"axes {short(axes)} must be listed in non-decreasing order (k-th wheel row order)"))
    return problems


def segment_masses(v: dict, n: int, problems: list) -> np.ndarray:
    """mass.segment_kg as (n,) floats (ones where the value is wrong, its problem appended)."""
    sm = v["mass"]["segment_kg"]
    if isinstance(sm, bool) or not isinstance(sm, (int, float, list)):
        problems.append(("mass.segment_kg", f"got {type(sm).__name__} {short(sm)}, expected a number or a list of {n} numbers"))
        seg = np.ones(n)
    else:
        seg = np.asarray(sm if isinstance(sm, list) else [sm] * n, dtype=object)
        if seg.shape != (n,):
            problems.append(("mass.segment_kg", f"got {len(sm)} values, expected {n} (geometry.n)"))
            seg = np.ones(n)
        elif not all(isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x < 1000 for x in seg):
            problems.append(("mass.segment_kg", f"got {short(sm)}, expected positive numbers < 1000 kg"))
            seg = np.ones(n)
        seg = seg.astype(float)
    return seg


def reduced_modes(v: dict, n: int, problems: list) -> tuple[tuple[int, ...], ...]:
    """modes.reduced as 0-based lifted axes per mode (the default set when absent), problems appended."""
    red = v["modes"]["reduced"]
    if red is None:
        reduced = default_reduced(n)
    else:
        reduced_l = []
        for i, s in enumerate(red):
            bad = [a for a in s if a > n]
            if bad:
                problems.append((f"modes.reduced[{i}]", f"got axes {short(s)}, expected axes 1..{n}"))
            if len(set(s)) != len(s):
                problems.append((f"modes.reduced[{i}]", f"got {short(s)}: an axis is listed twice"))
            reduced_l.append(tuple(sorted(a - 1 for a in s)))
        if () not in reduced_l:
            problems.append(("modes.reduced", f"got {short(red)}, expected the all-grounded mode [] among the modes (the fallback)"))
        reduced = tuple(reduced_l)
    return reduced


def node_problems(v: dict, n: int) -> list[tuple[str, str]]:
    """can.node_ids: one unique id per segment."""
    problems = []
    node_ids = v["can"]["node_ids"]
    if node_ids is not None:
        if len(node_ids) != n:
            problems.append(("can.node_ids", f"got {len(node_ids)} ids, expected {n} (one per segment)"))
        if len(set(node_ids)) != len(node_ids):
            problems.append(("can.node_ids", f"got {short(node_ids)}: ids must be unique"))
    return problems


def service_problems(v: dict, n: int) -> list[tuple[str, str]]:
    """The real-time, zenoh and selection sections against each other and the control period."""
    problems = []
    lead = v["realtime"]["selection_lead_s"]
    period = 1.0 / v["control"]["rate_hz"]
    if lead < period - 1e-9:
        problems.append(("realtime.selection_lead_s", f"got {lead:g}, expected >= one control period 1/control.rate_hz "
                                                      f"= {period:g} s (the selection for t_k is submitted on a tick "
                                                      f"before t_k; a shorter lead never submits it and the robot "
                                                      f"never switches)"))
    elif not lead < v["control"]["dT"]:
        problems.append(("realtime.selection_lead_s", f"got {lead:g}, expected < control.dT = {v['control']['dT']:g} "
                                                      f"(the selection for t_k is submitted at t_k - lead, after t_(k-1))"))
    rt = v["realtime"]
    if rt["zenoh_fifo_priority"] and rt["sched_fifo_priority"] and rt["zenoh_fifo_priority"] >= rt["sched_fifo_priority"]:
        problems.append(("realtime.zenoh_fifo_priority",
                         f"got {rt['zenoh_fifo_priority']}, expected below realtime.sched_fifo_priority = "
                         f"{rt['sched_fifo_priority']} (zenoh's threads must not preempt the control loop)"))
    z = v["zenoh"]
    if z["mode"] == "client" and z["listen"]:
        problems.append(("zenoh.listen", f"got {short(z['listen'])}: a zenoh client does not listen; use mode peer "
                                         f"to take local connections (a mocap), or drop listen"))
    if z["mode"] == "client" and not z["connect"] and not z["multicast_scouting"] and not z["config_file"]:
        problems.append(("zenoh.connect", "got []: a zenoh client needs a router to connect to, e.g. "
                                          "[\"tcp/192.168.1.10:7447\"]"))
    pr = v["selection"]["practicality"]
    if pr["liftable"] is not None and any(a > n for a in pr["liftable"]):
        problems.append(("selection.practicality.liftable", f"got {short(pr['liftable'])}, expected axes 1..{n}"))
    return problems
