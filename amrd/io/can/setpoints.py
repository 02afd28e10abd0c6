"""The one path between the controller's values and the nodes' raw values, for both protocols.

Out (`SetPointPipeline.command`): the calibrated command of one tick (amrd.runtime.ports.ActuatorCommand)
-> per node in axis order the raw set-point the wire carries: the calibration (raw yaw-rate command =
yaw_motor_sign x phi_dot command, raw wheel rate = wheel_sign x rho_dot command; amrd.build.calibration), the
wheels placed in their node's slots 0 / 1, every value clamped to the protocol's DBC range and a
non-finite one sent as 0. Protocol 1's Command encoders and protocol 2's SyncCommand / CommandHigh slots
both take their values from here, so clamping and calibration cannot differ between them.

Back (`SetPointPipeline.reading`): the raw joint and wheel values the nodes reported -> calibrated values
(phi = yaw_sign wrap(raw - yaw_offset), phi_dot = yaw_sign raw, rho = wheel_sign raw).

Which node drives which segment (calibration.node_ids) is the link's table of node ids: node i of the
pipeline is segment i, whatever its id.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_INF = float("inf")
_NINF = -_INF
_ZEROS = [0.0] * 64


@dataclass(frozen=True)
class NodeSetpoints:
    """One tick's raw set-points (plain lists of Python floats / bools: what the frame packer reads): `flat` the
    yaw rate of every node in axis order, then the wheel slots node by node (slot 0, slot 1; a slot without a
    wheel 0.0), `lift` per node, and the common `enable`. `yaw` / `wheels` are the same values per node."""

    flat: list
    lift: list
    enable: bool

    @property
    def yaw(self) -> list:
        return self.flat[:len(self.lift)]

    @property
    def wheels(self) -> list:
        """Per node (slot 0, slot 1)."""
        n, f = len(self.lift), self.flat
        return [(f[n + 2 * i], f[n + 2 * i + 1]) for i in range(n)]


class SetPointPipeline:
    """`cal`: amrd.build.calibration.Calibration; `wheel_slots`: wheel k -> (axis, slot); `yaw_range` /
    `wheel_range`: the protocol's DBC ranges of a node's yaw-rate and wheel-rate set-point.

    command() is plain Python over the values of one tick (two list comprehensions; the calibration's own
    array operations when the build has one): cheaper than numpy calls for a few dozen values, and lighter on
    cold caches."""

    def __init__(self, cal, wheel_slots, n: int, yaw_range: tuple, wheel_range: tuple):
        self.cal = cal
        self.active = not cal.identity
        self.wheel_slots = list(wheel_slots)
        self.n = n
        self.yaw_range = (float(yaw_range[0]), float(yaw_range[1]))
        self.wheel_range = (float(wheel_range[0]), float(wheel_range[1]))
        # wheel k -> its place in NodeSetpoints.flat
        self._dest = [n + 2 * j + slot for j, slot in self.wheel_slots]

    @classmethod
    def for_protocol(cls, proto, cal, wheel_slots, n: int) -> SetPointPipeline:
        """The pipeline with the set-point ranges of protocol module `proto` (firmware_protocol.protocol)."""
        kind = "SyncCommand" if getattr(proto, "FD", False) else "Command"
        return cls(cal, wheel_slots, n, proto.signal_range(kind, "YawRate"), proto.signal_range(kind, "WheelRate0"))

    def command(self, cmd) -> NodeSetpoints:
        """The calibrated command -> the raw, clamped set-points of every node (a non-finite value -> 0)."""
        yaw_rate = np.asarray(cmd.yaw_rate, dtype=float)
        wheel_rate = np.asarray(cmd.wheel_rate, dtype=float)
        if self.active:
            yaw_rate = self.cal.yaw_rate_cmd(yaw_rate)
            wheel_rate = self.cal.wheel_cmd(wheel_rate)
        lo, hi = self.yaw_range
        # in range as is; below / above (finite) clamped; NaN and +-inf 0.0
        flat = [v if lo <= v <= hi else lo if _NINF < v < lo else hi if hi < v < _INF else 0.0
                for v in yaw_rate.tolist()]
        flat += _ZEROS[:2 * self.n] if 2 * self.n <= len(_ZEROS) else [0.0] * (2 * self.n)
        lo, hi = self.wheel_range
        for d, v in zip(self._dest, wheel_rate.tolist()):
            flat[d] = v if lo <= v <= hi else lo if _NINF < v < lo else hi if hi < v < _INF else 0.0
        return NodeSetpoints(flat, np.asarray(cmd.lift, dtype=bool).tolist(), bool(cmd.enable))

    def reading(self, phi, phi_dot, rho, rho_dot) -> tuple:
        """Raw (n,) joint and (n_w,) wheel values -> calibrated copies (phi, phi_dot, rho, rho_dot)."""
        if not self.active:
            return phi.copy(), phi_dot.copy(), rho.copy(), rho_dot.copy()
        c = self.cal
        return c.phi(phi), c.phi_dot(phi_dot), c.wheel(rho), c.wheel(rho_dot)
