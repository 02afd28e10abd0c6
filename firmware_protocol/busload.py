"""Bus-load figures computed from the DBC files (so they cannot go stale).

Classic CAN (protocol 1, ``amr.dbc``), 11-bit ids, payload of ``s`` bytes, *worst-case* bit
stuffing, 3-bit interframe space included (Davis, Burns, Bril, Lukkien, "Controller Area Network
(CAN) schedulability analysis: refuted, revisited and revised", Real-Time Systems 35, 2007,
eq. (1))::

    bits(s) = 8*s + 47 + floor((34 + 8*s - 1) / 4)        # 135 bits for 8 bytes

CAN FD (protocol 2, ``amr_fd.dbc``), 11-bit ids, bit-rate switching (ISO 11898-1:2015 frame
format). Arbitration phase at the nominal rate: SOF, id, RRS, IDE, FDF, res, BRS (17 bits, up to
4 dynamic stuff bits) and CRC delimiter, ACK, ACK delimiter, EOF, IFS (13 bits)::

    nominal_bits = 17 + 4 + 13 = 34

Data phase at the data rate: ESI + DLC (5 bits) and the payload, with the rest of the worst-case
dynamic stuffing of the region SOF..payload, then the stuff count (4 bits), the CRC (17 bits up
to 16 bytes, 21 above) and its fixed stuff bits (one before the stuff count, one every 4 bits)::

    data_bits(s) = 5 + 8*s + (floor((21 + 8*s) / 4) - 4) + 4 + crc + 1 + (4 + crc) // 4
                 # 193 bits for 16 bytes, 678 for 64

Traffic model, from the DBC attribute ``AmrSchedule`` of each message:

* ``ControlTick``: once per control tick: protocol 1 Sync once and Command_k, Feedback_k,
  WheelFeedback_k for every node k = 1..n (WheelFeedback counted for every node: worst case, all
  nodes wheeled); protocol 2 SyncCommand once, CommandHigh when n > 8 (it carries nodes 9..16),
  Feedback_k for every node;
* ``Fixed``: every ``GenMsgCycleTime`` ms whatever the control rate (Heartbeat_k), and EStop
  counted at its repeat period as if asserted (worst case);
* ``Event``: Reset, operator-initiated, not counted.

Per-node messages are counted from node 1's definition (every copy is identical), so a node count
above the protocol's ids (protocol 1: 15) is a model of a bigger bus, not a runnable build.

Several buses (``--buses K``): nodes 1..n split into K runs of consecutive ids (the first buses take
the extra node of an uneven split), and on each bus exactly the frames :mod:`.routing` puts there
(what amrd's MultiBus sends): the node frames of its nodes, every broadcast frame (Sync /
SyncCommand, EStop), CommandHigh only where a node 9..16 is. The figure of a robot is its busiest bus.

``python -m firmware_protocol.busload [n_nodes] [rate_hz] [--fd] [--buses K] [--json] [--table]``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import asdict, dataclass

from . import codec, codec_fd
from .routing import buses_for

_NODE_RE = re.compile(r"_(\d+)$")
#: node counts the model accepts (a CAN FD set-point frame pair carries at most 16 nodes)
MAX_MODEL_NODES = 16
TABLE_NODES = (8, 16)
TABLE_RATES_HZ = (100, 250, 500, 1000)


def frame_bits_worst_case(payload_bytes: int, extended: bool = False) -> int:
    """Worst-case stuffed length of a classic CAN data frame incl. the 3-bit interframe space."""
    if not 0 <= payload_bytes <= 8:
        raise ValueError(f"classic CAN payload is 0..8 bytes, got {payload_bytes}")
    g = 54 if extended else 34
    return 8 * payload_bytes + g + 13 + (g + 8 * payload_bytes - 1) // 4


def frame_bits_nominal(payload_bytes: int, extended: bool = False) -> int:
    """Unstuffed length of a classic CAN data frame incl. the 3-bit interframe space."""
    return 8 * payload_bytes + (67 if extended else 47)


FD_PAYLOADS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def _fd_check(payload_bytes: int) -> int:
    if payload_bytes not in FD_PAYLOADS:
        raise ValueError(f"CAN FD payload is one of {FD_PAYLOADS} bytes, got {payload_bytes}")
    return 17 if payload_bytes <= 16 else 21


def fd_frame_bits_worst_case(payload_bytes: int) -> tuple[int, int]:
    """(arbitration-phase bits, data-phase bits) of a CAN FD frame with bit-rate switching,
    11-bit id, worst-case stuffing, 3-bit interframe space included."""
    crc = _fd_check(payload_bytes)
    d = 8 * payload_bytes
    return 34, 5 + d + ((21 + d) // 4 - 4) + 4 + crc + 1 + (4 + crc) // 4


def fd_frame_bits_nominal(payload_bytes: int) -> tuple[int, int]:
    """(arbitration-phase bits, data-phase bits) without dynamic stuff bits (the CRC's fixed
    stuff bits are always there)."""
    crc = _fd_check(payload_bytes)
    return 30, 5 + 8 * payload_bytes + 4 + crc + 1 + (4 + crc) // 4


@dataclass(frozen=True)
class BusLoad:
    n_nodes: int
    rate_hz: float
    bitrate: int
    frames_per_tick: int          # ControlTick frames per control tick
    bits_per_tick: int            # their worst-case bits (FD: arbitration phase + data phase)
    nominal_bits_per_tick: int    # unstuffed
    fixed_frames_per_s: float     # heartbeats, e-stop repeats
    fixed_bits_per_s: float       # worst-case
    load: float                   # worst-case fraction of the bus time at rate_hz
    tick_burst_s: float           # worst-case bus time of one tick's frames
    fd: bool = False
    data_bitrate: int | None = None   # FD data phase
    fixed_time_per_s: float = 0.0     # worst-case bus time per second of the fixed-rate traffic
    load_unstuffed: float = 0.0       # the same without dynamic stuff bits
    nodes: tuple[int, ...] = ()       # the node ids on this bus (one bus: 1..n_nodes)

    @property
    def protocol(self) -> int:
        return 2 if self.fd else 1

    def max_rate_hz(self, limit: float = 0.5) -> float:
        """Highest control rate with worst-case load <= limit."""
        return (limit - self.fixed_time_per_s) / self.tick_burst_s

    def as_dict(self) -> dict:
        d = asdict(self)
        d["protocol"] = self.protocol
        d["max_rate_hz_at_50pct"] = self.max_rate_hz(0.5)
        d["exceeds_node_ids"] = self.n_nodes > (codec_fd if self.fd else codec).MAX_NODES
        return d


def _node_of(name: str) -> int | None:
    m = _NODE_RE.search(name)
    return int(m.group(1)) if m else None


def _slot_nodes(m) -> set[int]:
    """Nodes whose set-point slots a broadcast message carries (empty: not a slot frame)."""
    return {int(mm.group(2)) for s in m.signals if (mm := codec_fd.SLOT_RE.match(s.name))}


def split_nodes(n_nodes: int, buses: int) -> list[tuple[int, ...]]:
    """Nodes 1..n_nodes as `buses` runs of consecutive ids, sizes differing by at most one (the first
    buses the larger)."""
    if isinstance(buses, bool) or not isinstance(buses, int) or not 1 <= buses <= n_nodes:
        raise ValueError(f"buses must be 1..n_nodes ({n_nodes}), got {buses!r}")
    q, r = divmod(n_nodes, buses)
    out, k = [], 1
    for i in range(buses):
        size = q + (1 if i < r else 0)
        out.append(tuple(range(k, k + size)))
        k += size
    return out


def bus_load(n_nodes: int = 8, rate_hz: float | None = None, bitrate: int | None = None,
             fd: bool = False, data_bitrate: int | None = None) -> BusLoad:
    """Bus load for ``n_nodes`` nodes (ids 1..n) on one bus at control rate ``rate_hz``; ``fd``:
    protocol 2 (CAN FD) with data phase at ``data_bitrate`` (default: the DBC's BaudrateCANFD)."""
    return bus_loads(n_nodes, rate_hz, bitrate, fd, data_bitrate, buses=1)[0]


def bus_loads(n_nodes: int = 8, rate_hz: float | None = None, bitrate: int | None = None,
              fd: bool = False, data_bitrate: int | None = None, buses: int = 1) -> list[BusLoad]:
    """The load of each of `buses` buses carrying nodes 1..n_nodes (split_nodes), every bus at the
    same bit rates; each counts the frames firmware_protocol.routing puts on it."""
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int) or not 1 <= n_nodes <= MAX_MODEL_NODES:
        raise ValueError(f"n_nodes must be 1..{MAX_MODEL_NODES}, got {n_nodes!r}")
    groups = split_nodes(n_nodes, buses)
    return [_bus_load(n_nodes, rate_hz, bitrate, fd, data_bitrate, groups, i) for i in range(len(groups))]


def _bus_load(n_nodes, rate_hz, bitrate, fd, data_bitrate, groups, index) -> BusLoad:
    """Bus `index` of a robot whose nodes are wired as `groups`."""
    p = codec_fd if fd else codec
    rate_hz = float(rate_hz or p.DEFAULT_CONTROL_RATE_HZ)
    bitrate = int(bitrate or p.DEFAULT_BITRATE)
    dbr = int(data_bitrate or codec_fd.DATA_BITRATE) if fd else None
    if not rate_hz > 0 or bitrate <= 0 or (dbr is not None and dbr <= 0):
        raise ValueError("rate_hz and the bit rates must be > 0")
    db = p.database()
    frames = bits = nominal = 0
    t_tick = t_tick_nom = 0.0
    fixed_frames = fixed_bits = fixed_time = fixed_time_nom = 0.0

    def cost(length: int, extended: bool, stuffed: bool) -> tuple[int, float]:
        if fd:
            a, d = (fd_frame_bits_worst_case if stuffed else fd_frame_bits_nominal)(length)
            return a + d, a / bitrate + d / dbr
        b = (frame_bits_worst_case if stuffed else frame_bits_nominal)(length, extended)
        return b, b / bitrate

    for m in db.messages:
        node = _node_of(m.name)
        if node is not None and node != 1:
            continue  # per-node copies: node 1's definition, counted once per node on this bus
        kind = p.frame_kind(m.frame_id)[0]
        if node == 1:
            copies = sum(1 for k in range(1, n_nodes + 1) if index in buses_for(kind, k, groups))
        else:
            copies = 1 if index in buses_for(kind, None, groups) else 0
        if not copies:
            continue  # e.g. CommandHigh on a bus without nodes 9..16
        sched = m.dbc.attributes["AmrSchedule"].value if "AmrSchedule" in m.dbc.attributes else 2
        sched = db.dbc.attribute_definitions["AmrSchedule"].choices[sched]
        wc_bits, wc_t = cost(m.length, m.is_extended_frame, True)
        nom_bits, nom_t = cost(m.length, m.is_extended_frame, False)
        if sched == "ControlTick":
            frames += copies
            bits += copies * wc_bits
            nominal += copies * nom_bits
            t_tick += copies * wc_t
            t_tick_nom += copies * nom_t
        elif sched == "Fixed" or (m.name == "EStop" and m.cycle_time):
            per_s = copies * 1000.0 / m.cycle_time
            fixed_frames += per_s
            fixed_bits += per_s * wc_bits
            fixed_time += per_s * wc_t
            fixed_time_nom += per_s * nom_t
    load = t_tick * rate_hz + fixed_time
    return BusLoad(n_nodes, rate_hz, bitrate, frames, bits, nominal, fixed_frames, fixed_bits,
                   load, t_tick, fd, dbr, fixed_time, t_tick_nom * rate_hz + fixed_time_nom, tuple(groups[index]))


def summary(loads: list[BusLoad]) -> dict:
    """One JSON document for a robot: one bus as BusLoad.as_dict(); several: the busiest bus's load,
    the highest rate every bus allows and each bus's figures under "buses"."""
    if len(loads) == 1:
        return loads[0].as_dict()
    per = [b.as_dict() for b in loads]
    busiest = max(per, key=lambda d: d["load"])
    return {"n_nodes": loads[0].n_nodes, "rate_hz": loads[0].rate_hz, "fd": loads[0].fd,
            "protocol": loads[0].protocol, "n_buses": len(loads), "load": busiest["load"],
            "busiest_bus": per.index(busiest), "max_rate_hz_at_50pct": min(d["max_rate_hz_at_50pct"] for d in per),
            "exceeds_node_ids": busiest["exceeds_node_ids"], "buses": per}


def report(n_nodes: int = 8, rate_hz: float | None = None, fd: bool = False,
           data_bitrate: int | None = None, buses: int = 1) -> str:
    loads = bus_loads(n_nodes, rate_hz, fd=fd, data_bitrate=data_bitrate, buses=buses)
    b = loads[0]
    if fd:
        rates = (f"CAN FD, {b.bitrate / 1e6:g} Mbit/s arbitration, {b.data_bitrate / 1e6:g} Mbit/s "
                 f"data (protocol 2)")
    else:
        rates = f"classic CAN, {b.bitrate / 1e6:g} Mbit/s (protocol 1)"
    wired = "" if buses == 1 else f" on {buses} buses"
    lines = [f"n = {b.n_nodes} nodes{wired}, control rate {b.rate_hz:g} Hz, {rates}, worst-case bit stuffing, "
             f"3-bit IFS included"]
    for i, b in enumerate(loads):
        pre = "" if buses == 1 else f"bus {i} (nodes {b.nodes[0]}-{b.nodes[-1]}): "
        lines += [
            f"{pre}per control tick: {b.frames_per_tick} frames, {b.bits_per_tick} bits "
            f"({b.nominal_bits_per_tick} unstuffed), bus time {b.tick_burst_s * 1e3:.3f} ms",
            f"{pre}fixed-rate traffic: {b.fixed_frames_per_s:g} frames/s, {b.fixed_bits_per_s:g} bit/s",
            f"{pre}bus load at {b.rate_hz:g} Hz: {100 * b.load:.1f} %",
            f"{pre}highest control rate with load <= 50 %: {b.max_rate_hz(0.5):.1f} Hz",
        ]
    if buses > 1:
        s = summary(loads)
        lines.append(f"busiest bus: {100 * s['load']:.1f} %; highest control rate with every bus <= 50 %: "
                     f"{s['max_rate_hz_at_50pct']:.1f} Hz")
    if b.as_dict()["exceeds_node_ids"]:
        lines.append(f"(a model: protocol {b.protocol} addresses at most "
                     f"{(codec_fd if fd else codec).MAX_NODES} nodes)")
    return "\n".join(lines)


#: (protocol 2, buses) rows of the table beyond one bus
TABLE_FD_BUSES = (2,)


def table(data_bitrate: int | None = None) -> str:
    """Markdown table: worst-case load for TABLE_NODES x TABLE_RATES_HZ, classic and FD on one bus,
    FD on TABLE_FD_BUSES buses (the busiest bus)."""
    head = "| protocol | n | " + " | ".join(f"{r} Hz" for r in TABLE_RATES_HZ) + " | max rate at 50 % |"
    out = [head, "|" + "---|" * (len(TABLE_RATES_HZ) + 3)]
    for fd, buses in [(False, 1), (True, 1)] + [(True, k) for k in TABLE_FD_BUSES]:
        for n in TABLE_NODES:
            loads = [summary(bus_loads(n, r, fd=fd, data_bitrate=data_bitrate, buses=buses)) for r in TABLE_RATES_HZ]
            b = loads[0]
            b0 = bus_load(n, TABLE_RATES_HZ[0], fd=fd, data_bitrate=data_bitrate)
            if fd:
                name = f"2, CAN FD {b0.bitrate / 1e6:g}/{b0.data_bitrate / 1e6:g} Mbit/s"
                if buses > 1:
                    name += f", {buses} buses of {n // buses}"
            else:
                name = f"1, classic {b0.bitrate / 1e6:g} Mbit/s"
            mark = "\\*" if b["exceeds_node_ids"] else ""
            cells = " | ".join(f"{100 * x['load']:.1f} %" for x in loads)
            out.append(f"| {name} | {n}{mark} | {cells} | {b['max_rate_hz_at_50pct']:.0f} Hz |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_protocol.busload",
                                 description="Worst-case CAN bus load of the AMR protocol, from the DBC.")
    ap.add_argument("n_nodes", nargs="?", type=int, default=8, help="nodes of the robot (1..16), default 8")
    ap.add_argument("rate_hz", nargs="?", type=float, default=None,
                    help="control rate [Hz], default the DBC's AmrControlRateHz")
    ap.add_argument("--fd", action="store_true", help="protocol 2 (CAN FD, amr_fd.dbc)")
    ap.add_argument("--buses", type=int, default=1, metavar="K",
                    help="the nodes on K buses of consecutive ids (as can.buses wires them); the load of each bus")
    ap.add_argument("--data-bitrate", type=int, default=None,
                    help="CAN FD data-phase bit rate [bit/s], default the DBC's BaudrateCANFD")
    ap.add_argument("--json", action="store_true",
                    help='one JSON object: {"load": fraction, "max_rate_hz_at_50pct": Hz, ...}; with --buses K > 1 '
                         'the busiest bus\'s load and each bus under "buses"')
    ap.add_argument("--table", action="store_true",
                    help="the markdown table of n = 8, 16 at 100..1000 Hz (classic, FD, FD on two buses)")
    args = ap.parse_args(argv)
    if args.data_bitrate is not None and not args.fd and not args.table:
        ap.error("--data-bitrate needs --fd")
    if args.table:
        try:
            print(table(args.data_bitrate))
        except ValueError as e:
            ap.error(str(e))
        return 0
    try:
        if args.json:
            loads = bus_loads(args.n_nodes, args.rate_hz, fd=args.fd, data_bitrate=args.data_bitrate, buses=args.buses)
            print(json.dumps(summary(loads), sort_keys=True))
        else:
            print(report(args.n_nodes, args.rate_hz, fd=args.fd, data_bitrate=args.data_bitrate, buses=args.buses))
    except ValueError as e:
        ap.error(str(e))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
