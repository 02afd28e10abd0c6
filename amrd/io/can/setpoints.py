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


@dataclass(frozen=True)
class NodeSetpoints:
    """One tick's raw set-points, per node in axis order (numpy arrays, read-only by convention): yaw (n,),
    wheels (n, 2) (slot 0, slot 1; a slot without a wheel 0), lift (n,) bool, the common enable, and `flat`:
    yaw and wheels as one (3n,) vector (yaw of every node, then the wheel slots node by node; yaw and wheels
    are views of it), what the frame packer reads."""

    yaw: np.ndarray
    wheels: np.ndarray
    lift: np.ndarray
    enable: bool
    flat: np.ndarray


class SetPointPipeline:
    """`cal`: amrd.build.calibration.Calibration; `wheel_slots`: wheel k -> (axis, slot); `yaw_range` /
    `wheel_range`: the protocol's DBC ranges of a node's yaw-rate and wheel-rate set-point.

    command() is a few array operations for all nodes at once (no per-node Python), yaw rates and wheel
    rates clamped together; the frame packer (amrd.io.can.txframes) takes its arrays as they are."""

    def __init__(self, cal, wheel_slots, n: int, yaw_range: tuple, wheel_range: tuple):
        self.cal = cal
        self.active = not cal.identity
        self.wheel_slots = list(wheel_slots)
        self.n = n
        self.yaw_range = (float(yaw_range[0]), float(yaw_range[1]))
        self.wheel_range = (float(wheel_range[0]), float(wheel_range[1]))
        nw = len(self.wheel_slots)
        # (yaw rates | wheel rates) -> their ranges and their places in NodeSetpoints.flat
        self._lo = np.array([self.yaw_range[0]] * n + [self.wheel_range[0]] * nw)
        self._hi = np.array([self.yaw_range[1]] * n + [self.wheel_range[1]] * nw)
        self._dest = np.array(list(range(n)) + [n + 2 * j + slot for j, slot in self.wheel_slots], dtype=np.intp)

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
        x = np.concatenate((yaw_rate, wheel_rate))
        v = np.minimum(np.maximum(x, self._lo), self._hi)  # NaN stays NaN, +-inf clamps: both zeroed below
        v[~np.isfinite(x)] = 0.0
        n = self.n
        flat = np.zeros(3 * n)
        flat[self._dest] = v
        return NodeSetpoints(flat[:n], flat[n:].reshape(n, 2), np.asarray(cmd.lift, dtype=bool), bool(cmd.enable), flat)

    def reading(self, phi, phi_dot, rho, rho_dot) -> tuple:
        """Raw (n,) joint and (n_w,) wheel values -> calibrated copies (phi, phi_dot, rho, rho_dot)."""
        if not self.active:
            return phi.copy(), phi_dot.copy(), rho.copy(), rho_dot.copy()
        c = self.cal
        return c.phi(phi), c.phi_dot(phi_dot), c.wheel(rho), c.wheel(rho_dot)
