"""Bus-load figures computed from ``amr.dbc`` (so they cannot go stale).

Frame length on the wire, classic CAN with 11-bit ids, payload of ``s`` bytes, *worst-case*
bit stuffing, 3-bit interframe space included (Davis, Burns, Bril, Lukkien, "Controller Area
Network (CAN) schedulability analysis: refuted, revisited and revised", Real-Time Systems 35,
2007, eq. (1))::

    bits(s) = 8*s + 47 + floor((34 + 8*s - 1) / 4)        # 135 bits for 8 bytes

Traffic model, from the DBC attribute ``AmrSchedule`` of each message:

* ``ControlTick``: once per control tick (Sync once; Command_k, Feedback_k, WheelFeedback_k for
  every node k = 1..n; WheelFeedback counted for every node: worst case, all nodes wheeled);
* ``Fixed``: every ``GenMsgCycleTime`` ms whatever the control rate (Heartbeat_k), and EStop
  counted at its repeat period as if asserted (worst case);
* ``Event``: Reset, operator-initiated, not counted.

``python -m firmware_protocol.busload [n_nodes] [rate_hz]`` prints the figures.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass

from . import codec

_NODE_RE = re.compile(r"_(\d+)$")


def frame_bits_worst_case(payload_bytes: int, extended: bool = False) -> int:
    """Worst-case stuffed length of a classic CAN data frame incl. the 3-bit interframe space."""
    if not 0 <= payload_bytes <= 8:
        raise ValueError(f"classic CAN payload is 0..8 bytes, got {payload_bytes}")
    g = 54 if extended else 34
    return 8 * payload_bytes + g + 13 + (g + 8 * payload_bytes - 1) // 4


def frame_bits_nominal(payload_bytes: int, extended: bool = False) -> int:
    """Unstuffed length of a classic CAN data frame incl. the 3-bit interframe space."""
    return 8 * payload_bytes + (67 if extended else 47)


@dataclass(frozen=True)
class BusLoad:
    n_nodes: int
    rate_hz: float
    bitrate: int
    frames_per_tick: int          # ControlTick frames per control tick
    bits_per_tick: int            # their worst-case bits
    nominal_bits_per_tick: int    # unstuffed
    fixed_frames_per_s: float     # heartbeats, e-stop repeats
    fixed_bits_per_s: float       # worst-case
    load: float                   # worst-case fraction of the bit rate at rate_hz
    tick_burst_s: float           # worst-case bus time of one tick's frames

    def max_rate_hz(self, limit: float = 0.5) -> float:
        """Highest control rate with worst-case load <= limit."""
        return (limit * self.bitrate - self.fixed_bits_per_s) / self.bits_per_tick


def _node_of(name: str) -> int | None:
    m = _NODE_RE.search(name)
    return int(m.group(1)) if m else None


def bus_load(n_nodes: int = 8, rate_hz: float | None = None, bitrate: int | None = None
             ) -> BusLoad:
    """Bus load for ``n_nodes`` nodes (ids 1..n) at control rate ``rate_hz``."""
    if not 1 <= n_nodes <= codec.MAX_NODES:
        raise ValueError(f"n_nodes must be 1..{codec.MAX_NODES}")
    rate_hz = float(rate_hz or codec.DEFAULT_CONTROL_RATE_HZ)
    bitrate = int(bitrate or codec.DEFAULT_BITRATE)
    db = codec.database()
    frames = bits = nominal = 0
    fixed_frames = fixed_bits = 0.0
    for m in db.messages:
        node = _node_of(m.name)
        if node is not None and not 1 <= node <= n_nodes:
            continue
        sched = m.dbc.attributes["AmrSchedule"].value if "AmrSchedule" in m.dbc.attributes else 2
        sched = db.dbc.attribute_definitions["AmrSchedule"].choices[sched]
        wc = frame_bits_worst_case(m.length, m.is_extended_frame)
        if sched == "ControlTick":
            frames += 1
            bits += wc
            nominal += frame_bits_nominal(m.length, m.is_extended_frame)
        elif sched == "Fixed" or (m.name == "EStop" and m.cycle_time):
            per_s = 1000.0 / m.cycle_time
            fixed_frames += per_s
            fixed_bits += per_s * wc
    load = (bits * rate_hz + fixed_bits) / bitrate
    return BusLoad(n_nodes, rate_hz, bitrate, frames, bits, nominal, fixed_frames, fixed_bits,
                   load, bits / bitrate)


def report(n_nodes: int = 8, rate_hz: float | None = None) -> str:
    b = bus_load(n_nodes, rate_hz)
    return "\n".join([
        f"n = {b.n_nodes} nodes, control rate {b.rate_hz:g} Hz, {b.bitrate / 1e6:g} Mbit/s, "
        f"worst-case bit stuffing, 3-bit IFS included",
        f"per control tick: {b.frames_per_tick} frames, {b.bits_per_tick} bits "
        f"({b.nominal_bits_per_tick} unstuffed), bus time {b.tick_burst_s * 1e3:.3f} ms",
        f"fixed-rate traffic: {b.fixed_frames_per_s:g} frames/s, {b.fixed_bits_per_s:g} bit/s",
        f"bus load at {b.rate_hz:g} Hz: {100 * b.load:.1f} %",
        f"highest control rate with load <= 50 %: {b.max_rate_hz(0.5):.1f} Hz",
    ])


if __name__ == "__main__":  # pragma: no cover
    args = sys.argv[1:]
    print(report(int(args[0]) if args else 8, float(args[1]) if len(args) > 1 else None))
