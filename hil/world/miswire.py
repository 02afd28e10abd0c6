"""Bring-up faults the HIL robot can be built with: a robot wired differently from its build file.

SPEC (`amr-hil commission --miswire SPEC`, scenario key `miswire:`): items separated by ",", segments
numbered 1..n as in the build file:

  swap:A/B          the nodes of segments A and B carry each other's id (ids set on the wrong segments)
  invert:A          segment A's yaw encoder is mounted the other way (reads -phi)
  offset:A/RAD      segment A's yaw encoder reads phi + RAD (zero offset)
  motor:A           segment A's yaw servo is wired reversed (its +1 turns the joint backwards; the joint's
                    encoder reads the joint as it turns)
  wheel:A           segment A's wheel unit is mirrored (its +1 turns the wheel backwards; its encoder agrees
                    with its motor)
  slow_pitch:A/S    segment A's pitch servo takes S seconds to lift or lower
  missing:A         segment A's node does not answer (dead or on another bit rate)
  version:A/V       segment A's node reports protocol version V

The plant stays the true robot; the faults live in the nodes (hil.world.nodes) and the pitch servos (hil.world.plant).
"""
from __future__ import annotations

from dataclasses import dataclass, field

KINDS = ("swap", "invert", "offset", "motor", "wheel", "slow_pitch", "missing", "version")


class MiswireError(ValueError):
    """A SPEC that cannot be used; str() is one line naming the item and what to write instead."""


@dataclass
class Miswire:
    swaps: list = field(default_factory=list)  # (a, b) 0-based segments
    inverted: set = field(default_factory=set)
    offset: dict = field(default_factory=dict)  # segment -> rad
    reversed_motor: set = field(default_factory=set)  # yaw servo wired reversed
    reversed_wheel: set = field(default_factory=set)
    slow_pitch: dict = field(default_factory=dict)  # segment -> s
    missing: set = field(default_factory=set)
    version: dict = field(default_factory=dict)  # segment -> protocol version
    spec: str = ""

    def node_ids(self, build) -> list[int]:
        ids = list(build.node_ids)
        for a, b in self.swaps:
            ids[a], ids[b] = ids[b], ids[a]
        return ids

    def encoder_sign(self, i: int) -> float:
        return -1.0 if i in self.inverted else 1.0

    def plant_changes(self) -> dict:
        """PlantParams fields for this miswiring."""
        return {"pitch_transition_axis": dict(self.slow_pitch)} if self.slow_pitch else {}

    @property
    def empty(self) -> bool:
        return not (self.swaps or self.inverted or self.offset or self.reversed_motor or self.reversed_wheel
                    or self.slow_pitch
                    or self.missing or self.version)


def parse(spec: str | None, n: int) -> Miswire:
    """SPEC -> Miswire for a robot of n segments; raises MiswireError (one line) on a bad item."""
    m = Miswire(spec=spec or "")
    if not spec or spec.strip() in ("", "none"):
        return m
    for item in spec.split(","):
        item = item.strip()
        kind, _, rest = item.partition(":")
        if kind not in KINDS:
            raise MiswireError(f"--miswire item {item!r}: unknown kind {kind!r}; expected one of {', '.join(KINDS)} "
                               f"(e.g. swap:2/3,invert:4,offset:5/0.05)")
        args = rest.split("/") if rest else []
        want = 2 if kind in ("swap", "offset", "slow_pitch", "version") else 1
        if len(args) != want:
            form = {"swap": "swap:A/B", "offset": "offset:A/RAD", "slow_pitch": "slow_pitch:A/S",
                    "version": "version:A/V"}.get(kind, f"{kind}:A")
            raise MiswireError(f"--miswire item {item!r}: expected {form} (segments 1..{n})")
        try:
            seg = int(args[0])
        except ValueError:
            raise MiswireError(f"--miswire item {item!r}: segment {args[0]!r} is not an integer 1..{n}") from None
        if not 1 <= seg <= n:
            raise MiswireError(f"--miswire item {item!r}: segment {seg} is outside 1..{n}")
        i = seg - 1
        try:
            val = float(args[1]) if want == 2 and kind != "swap" else None
            other = int(args[1]) if kind == "swap" else None
        except ValueError:
            raise MiswireError(f"--miswire item {item!r}: {args[1]!r} is not a number") from None
        if kind == "swap":
            if not 1 <= other <= n or other == seg:
                raise MiswireError(f"--miswire item {item!r}: expected two different segments 1..{n}")
            m.swaps.append((i, other - 1))
        elif kind == "invert":
            m.inverted.add(i)
        elif kind == "offset":
            if not abs(val) < 1.0:
                raise MiswireError(f"--miswire item {item!r}: offset {val:g} rad, expected |RAD| < 1")
            m.offset[i] = val
        elif kind == "motor":
            m.reversed_motor.add(i)
        elif kind == "wheel":
            m.reversed_wheel.add(i)
        elif kind == "slow_pitch":
            if not 0.0 < val <= 5.0:
                raise MiswireError(f"--miswire item {item!r}: pitch time {val:g} s, expected 0 < S <= 5")
            m.slow_pitch[i] = val
        elif kind == "missing":
            m.missing.add(i)
        else:
            if val != int(val) or not 0 <= val <= 255:
                raise MiswireError(f"--miswire item {item!r}: version {args[1]!r}, expected an integer 0..255")
            m.version[i] = int(val)
    return m
