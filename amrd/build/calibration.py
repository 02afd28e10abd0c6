"""The build file's `calibration:` section as arrays, and the raw <-> calibrated maps of the CAN link.

`amrctl commission` measures it (docs/commissioning.md); `amrd.io.can.link.CanLink` applies it, so the
controller only ever sees calibrated values:

  segment i is driven by node `node_ids[i]` (the measured mapping; default `can.node_ids`)
  phi_i      = yaw_sign_i * wrap(raw_yaw_i - yaw_offset_i)        (raw_yaw = yaw_sign_i * phi_i + yaw_offset_i)
  phi_dot_i  = yaw_sign_i * raw_yaw_rate_i
  raw yaw-rate command = yaw_motor_sign_i * phi_dot command_i     (a servo whose positive turns the joint back)
  rho_k, rho_dot_k, wheel command: times wheel_sign_k              (a wheel unit mounted mirrored)

A build without a `calibration:` section is taken as is (identity). A section with `verified: false` makes
the daemon refuse `start` unless `start {"force": true}` (amrd.runtime.machine.start_blockers).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi


def sign_problem(v) -> str | None:
    return None if v in (-1, 1) else f"got {v!r}, expected 1 or -1"


def wrap(a):
    """Angle(s) in [-pi, pi)."""
    return (np.asarray(a, dtype=float) + math.pi) % TWO_PI - math.pi


@dataclass(frozen=True, eq=False)
class Calibration:
    """Per-segment (n,) and per-wheel (n_w,) calibration arrays; `identity` when nothing needs mapping."""

    node_ids: tuple[int, ...]
    yaw_sign: np.ndarray
    yaw_offset: np.ndarray
    yaw_motor_sign: np.ndarray
    wheel_sign: np.ndarray
    verified: bool
    present: bool  # the build has a calibration section

    @property
    def identity(self) -> bool:
        return bool((self.yaw_sign == 1).all() and (self.yaw_offset == 0).all() and (self.yaw_motor_sign == 1).all()
                    and (self.wheel_sign == 1).all())

    # raw -> calibrated (the read side of the link)
    def phi(self, raw: np.ndarray) -> np.ndarray:
        return self.yaw_sign * wrap(raw - self.yaw_offset)

    def phi_dot(self, raw: np.ndarray) -> np.ndarray:
        return self.yaw_sign * raw

    def wheel(self, raw: np.ndarray) -> np.ndarray:
        return self.wheel_sign * raw

    # calibrated -> raw (the write side)
    def yaw_rate_cmd(self, cmd: np.ndarray) -> np.ndarray:
        return self.yaw_motor_sign * cmd

    def wheel_cmd(self, cmd: np.ndarray) -> np.ndarray:
        return self.wheel_sign * cmd


def from_build(build) -> Calibration:
    """The calibration of a validated build (identity and `present=False` without a section)."""
    n, nw = build.n, build.n_w
    sec = build.raw.get("calibration")
    ids = tuple(build.node_ids)
    if sec is None:
        one, onew = np.ones(n), np.ones(nw)
        return Calibration(ids, one, np.zeros(n), one.copy(), onew, True, False)

    def arr(key, default, size):
        v = sec.get(key)
        return np.asarray(v if v is not None else [default] * size, dtype=float)

    return Calibration(tuple(sec["node_ids"]) if sec.get("node_ids") else ids,
                       arr("yaw_sign", 1, n), arr("yaw_offset_rad", 0.0, n), arr("yaw_motor_sign", 1, n),
                       arr("wheel_sign", 1, nw), bool(sec["verified"]), True)


def length_problems(sec: dict | None, n: int, n_w: int) -> list[tuple[str, str]]:
    """Cross-field checks of a validated section: per-segment lists of n, per-wheel lists of n_w items."""
    if sec is None:
        return []
    out = []
    for key, size, what in (("node_ids", n, "segment"), ("yaw_sign", n, "segment"), ("yaw_offset_rad", n, "segment"),
                            ("yaw_motor_sign", n, "segment"), ("pitch_lift_s", n, "segment"),
                            ("pitch_ground_s", n, "segment"), ("wheel_sign", n_w, "active wheel")):
        v = sec.get(key)
        if v is not None and len(v) != size:
            out.append((f"calibration.{key}", f"got {len(v)} values, expected {size} (one per {what})"))
    ids = sec.get("node_ids")
    if ids and len(set(ids)) != len(ids):
        out.append(("calibration.node_ids", f"got {ids}: ids must be unique"))
    return out
