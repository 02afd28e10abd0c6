"""Obstacle motions a user brings: constant velocity, timed waypoints, and a seeded model of a person
pushing an obstacle on a stick (the paper's section 5 experiment: approach, hesitate, retreat, speed
changes). Pure functions of time; `amrd sim` samples them, the HIL's plant follows them with its kinematic
obstacle bodies. The obstacle documents (`OBSTACLE`, validated with amrd.build.schema) are the same in a HIL
scenario's `obstacles` list and in `amrd sim --obstacles FILE`.

  {id, radius, p0, vel, t0}        constant velocity: p(t) = p0 + vel (t - t0)
  {id, radius, path: [[t, x, y]]}  piecewise linear through the timed points, held before and after
  {id, radius, operator: {...}}    `operator_points`: a seeded walk of approach / hesitate / retreat moves
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amrd.build.schema import F, L, M



def _ordered(v):
    return None if None in v or v[0] <= v[1] else f"got {v}, expected [low, high] with low <= high"


def _range(default, lo: float, hi: float, doc: str):
    """A [low, high] interval a value is drawn from uniformly."""
    return L(F("float", min=lo, max=hi), default, length=2, check=_ordered, doc=doc)


OPERATOR = M({
    "start": L(F("float", min=-1e4, max=1e4), length=2, doc="where the obstacle starts [m]"),
    "target": L(F("float", min=-1e4, max=1e4), length=2, doc="the point it is pushed towards [m]"),
    "closest_m": F("float", 0.0, min=0.0, max=100.0, doc="nearest it gets to the target [m]"),
    "speed": _range([0.02, 0.06], 1e-4, 10.0, "approach speeds [m/s], drawn per move"),
    "retreat_speed": _range([0.03, 0.08], 1e-4, 10.0, "retreat speeds [m/s], drawn per move"),
    "move_m": _range([0.03, 0.12], 1e-4, 100.0, "length of one approach move [m]"),
    "hesitate_s": _range([0.3, 2.0], 0.0, 100.0, "pause after a move [s]"),
    "retreat_p": F("float", 0.3, min=0.0, max=1.0, doc="probability that a pause is followed by a partial retreat"),
    "retreat_m": _range([0.02, 0.08], 0.0, 100.0, "length of a partial retreat [m]"),
    "hold_s": _range([1.0, 3.0], 0.0, 100.0, "pause at the closest point [s]"),
    "t_start": F("float", 0.0, min=0.0, max=1e4, doc="the person starts moving at this time [s]"),
    "seed": F("int", 0, min=0, max=2**31 - 1, doc="added to the run's seed"),
})

OBSTACLE = M({
    "id": F("str"),
    "p0": L(F("float", min=-1e4, max=1e4), None, nullable=True, length=2, doc="position at t0 [m]"),
    "vel": L(F("float", min=-10.0, max=10.0), [0.0, 0.0], length=2),
    "t0": F("float", 0.0, min=-1e6, max=1e6),
    "radius": F("float", 0.03, min=0.0, max=10.0),
    "path": L(L(F("float", min=-1e6, max=1e6), length=3), None, nullable=True,
              doc="timed points [t, x, y]: piecewise linear, held before the first and after the last"),
    "operator": M(OPERATOR.fields, None, nullable=True, doc="a person pushing the obstacle (operator_points)"),
})

MAX_SPEED = 10.0  # [m/s] of a path segment


def obstacle_problems(o: dict, where: str) -> list[tuple[str, str]]:
    """Cross-field checks of a validated OBSTACLE document: exactly one motion, a path's times increasing."""
    kinds = [k for k in ("p0", "path", "operator") if o.get(k) is not None]
    if len(kinds) != 1:
        return [(where, f"give exactly one of p0 (with vel), path, operator; got {kinds or 'none'}")]
    out = []
    if o["path"] is not None:
        pts = o["path"]
        if len(pts) < 1:
            out.append((f"{where}.path", "expected at least one point [t, x, y]"))
        for i in range(1, len(pts)):
            dt = pts[i][0] - pts[i - 1][0]
            if dt <= 0:
                out.append((f"{where}.path[{i}]", f"t = {pts[i][0]:g} s is not after t = {pts[i - 1][0]:g} s; "
                                                  "times must increase strictly"))
                break
            v = math.hypot(pts[i][1] - pts[i - 1][1], pts[i][2] - pts[i - 1][2]) / dt
            if v > MAX_SPEED:
                out.append((f"{where}.path[{i}]", f"speed {v:.3g} m/s from the point before, at most {MAX_SPEED:g}"))
                break
    return out


@dataclass(frozen=True, eq=False)
class Track:
    """One obstacle's motion: constant velocity (points None) or piecewise linear through points (N, 3)."""

    id: str
    radius: float
    p0: tuple = (0.0, 0.0)
    vel: tuple = (0.0, 0.0)
    t0: float = 0.0
    points: np.ndarray | None = None

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position (2,) and velocity (2,) at time t."""
        if self.points is None:
            v = np.asarray(self.vel, dtype=float)
            return np.asarray(self.p0, dtype=float) + v * (t - self.t0), v.copy()
        P = self.points
        if t <= P[0, 0] or P.shape[0] == 1:
            return P[0, 1:].copy(), np.zeros(2)
        if t >= P[-1, 0]:
            return P[-1, 1:].copy(), np.zeros(2)
        i = int(np.searchsorted(P[:, 0], t, side="right")) - 1
        a = (t - P[i, 0]) / (P[i + 1, 0] - P[i, 0])
        v = (P[i + 1, 1:] - P[i, 1:]) / (P[i + 1, 0] - P[i, 0])
        return P[i, 1:] + a * (P[i + 1, 1:] - P[i, 1:]), v

    @property
    def tracked(self) -> bool:
        return self.points is not None


def operator_points(op: dict, seed: int, horizon_s: float) -> np.ndarray:
    """Timed points (N, 3) of a person pushing the obstacle from `start` towards `target` until `horizon_s`:
    moves of a random length at a random speed, each followed by a pause (hesitation) and, with
    probability retreat_p, a partial retreat; at closest_m from the target a longer hold, then a full
    retreat to the start, and again. Seeded (numpy default_rng(seed + op.seed))."""
    rng = np.random.default_rng(int(seed) + int(op["seed"]))
    start = np.asarray(op["start"], dtype=float)
    target = np.asarray(op["target"], dtype=float)
    span = target - start
    dist = float(np.hypot(*span))
    if dist <= op["closest_m"]:
        return np.array([[0.0, *start]])
    e = span / dist
    reach = dist - op["closest_m"]  # how far along start -> target the obstacle may go
    t, s = float(op["t_start"]), 0.0
    pts = [(0.0, 0.0)] if t > 0 else []
    pts.append((t, s))

    def u(r):
        return float(rng.uniform(r[0], r[1]))

    for _ in range(10000):
        if t >= horizon_s:
            break
        if s < reach - 1e-9:  # approach one move
            s_new = min(reach, s + u(op["move_m"]))
            t += (s_new - s) / u(op["speed"])
            s = s_new
            pts.append((t, s))
            t += u(op["hold_s"] if s >= reach - 1e-9 else op["hesitate_s"])
            pts.append((t, s))
            if s < reach - 1e-9 and rng.random() < op["retreat_p"]:
                s_new = max(0.0, s - u(op["retreat_m"]))
                t += (s - s_new) / u(op["retreat_speed"])
                s = s_new
                pts.append((t, s))
        else:  # at the closest point: back to the start, pause, again
            t += s / u(op["retreat_speed"])
            s = 0.0
            pts.append((t, s))
            t += u(op["hesitate_s"])
            pts.append((t, s))
    out = np.array([(tt, *(start + ss * e)) for tt, ss in pts], dtype=float)
    keep = np.concatenate([[True], np.diff(out[:, 0]) > 1e-9])  # drop zero-length pauses
    return out[keep]


def make_track(o: dict, seed: int = 0, horizon_s: float = 600.0) -> Track:
    """The Track of a validated OBSTACLE document."""
    if o.get("operator") is not None:
        return Track(o["id"], float(o["radius"]), points=operator_points(o["operator"], seed, horizon_s))
    if o.get("path") is not None:
        return Track(o["id"], float(o["radius"]), points=np.asarray(o["path"], dtype=float).reshape(-1, 3))
    return Track(o["id"], float(o["radius"]), tuple(o["p0"]), tuple(o["vel"]), float(o["t0"]))


def sampler(tracks: list[Track]):
    """t -> (positions (k, 2), velocities (k, 2)) of the tracks: the `obstacle` argument of amrd.sim.simulate."""
    def at(t: float):
        if not tracks:
            return np.zeros((0, 2)), np.zeros((0, 2))
        pv = [tr.at(t) for tr in tracks]
        return np.array([p for p, _ in pv]), np.array([v for _, v in pv])
    return at
