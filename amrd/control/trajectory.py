"""Desired head trajectories w_d(t) and their derivatives.

The body trails the head in +e(theta_h) (docs/design.md §Model), so moving head-first means travelling
along e(theta_h + pi). Each trajectory maps absolute time t [s] to (w_d (3,), w_d_dot (3,)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Hold:
    """Stay at w0."""

    w0: tuple[float, float, float]

    def __call__(self, t: float):
        return np.asarray(self.w0, dtype=float), np.zeros(3)

    def describe(self) -> dict:
        return {"type": "hold", "w0": list(self.w0)}


@dataclass(frozen=True)
class Line:
    """Straight line from w0 at t0, head-first at `speed` [m/s], attitude kept. The paper's w_d = [0.01t, 0, pi]
    is Line((0, 0, pi), t0=0, speed=0.01)."""

    w0: tuple[float, float, float]
    t0: float
    speed: float

    def __call__(self, t: float):
        x0, y0, th = self.w0
        c, s = math.cos(th + math.pi), math.sin(th + math.pi)
        tau = t - self.t0
        wd = np.array([x0 + self.speed * tau * c, y0 + self.speed * tau * s, th])
        return wd, np.array([self.speed * c, self.speed * s, 0.0])

    def describe(self) -> dict:
        return {"type": "line", "w0": list(self.w0), "t0": self.t0, "speed": self.speed}


@dataclass(frozen=True)
class Arc:
    """Circular arc from w0 at t0, head-first at `speed` [m/s] on a circle of `radius` [m];
    `radius` > 0 turns left (counter-clockwise), < 0 turns right."""

    w0: tuple[float, float, float]
    t0: float
    speed: float
    radius: float

    def __call__(self, t: float):
        x0, y0, th0 = self.w0
        om = self.speed / self.radius  # heading rate
        tau = t - self.t0
        psi0 = th0 + math.pi  # direction of travel
        psi = psi0 + om * tau
        # centre to the left of travel for radius > 0
        cx, cy = x0 - self.radius * math.sin(psi0), y0 + self.radius * math.cos(psi0)
        x, y = cx + self.radius * math.sin(psi), cy - self.radius * math.cos(psi)
        wd = np.array([x, y, th0 + om * tau])
        return wd, np.array([self.speed * math.cos(psi), self.speed * math.sin(psi), om])

    def describe(self) -> dict:
        return {"type": "arc", "w0": list(self.w0), "t0": self.t0, "speed": self.speed, "radius": self.radius}


PAPER_SPEED = 0.01  # [m/s], section 4


def paper_trajectory() -> Line:
    """Section 4: w_d = [0.01 t, 0, pi]."""
    return Line((0.0, 0.0, math.pi), 0.0, PAPER_SPEED)


TRAJECTORY_TYPES = ("line", "arc", "paper", "hold")


def from_spec(spec: dict, w0, t0: float = 0.0):
    """The trajectory that a spec names (a validated `trajectory` command, a HIL scenario's reference),
    starting from the pose w0 at time t0:
      line   Line(w0, t0, spec["speed"])
      arc    Arc(w0, t0, spec["speed"], spec["radius"])
      paper  section 4's w_d = [0.01 t, 0, pi], a head-first line at PAPER_SPEED: anchored at w0, so that
             a start anywhere else never commands a jump back to the origin
      hold   Hold(w0)
    Raises ValueError for any other type."""
    w0 = tuple(float(x) for x in w0)
    typ = spec.get("type")
    if typ == "line":
        return Line(w0, t0, float(spec["speed"]))
    if typ == "arc":
        return Arc(w0, t0, float(spec["speed"]), float(spec["radius"]))
    if typ == "paper":
        return Line(w0, t0, PAPER_SPEED)
    if typ == "hold":
        return Hold(w0)
    raise ValueError(f"trajectory type: got {typ!r}, expected one of {', '.join(TRAJECTORY_TYPES)}")
