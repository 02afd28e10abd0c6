"""The plant's compiled passes over chipmunk's bodies and constraints (`hil.world.body_kernel`), where loaded.

`BodyIO.make` gives them for one plant (its bodies, yaw motors and wheel contacts), or None: the numpy path
(AMRD_KERNEL=numpy), a pymunk without its C API, or an ABI on which `body_kernel`'s check failed; the plant then makes
the same calls through cffi (`hil.world.chipmunk`, `hil.world.plant_wheels`). What each pass reads and writes is the
cffi code's, in its order, with the same values.
"""
from __future__ import annotations

import numpy as np

from hil.world import chipmunk as cm
from hil.world import kernels


def yaw_motors(loop, cmd: np.ndarray, h: float, phi, motors: list, last_rate, last_torque, torque_nm: float,
               full: float) -> tuple[list, list]:
    """The yaw servos' substep through cffi: with a play (`loop.p.backlash_rad` > 0) `VelocityLoops.servo` over the
    joints `phi()` and the motors' impulses, the held forces the last torques (at first `torque_nm` each), else the
    loops' step at the torque `full`; each motor's rate and max force set where changed -> (rates, torques) set."""
    if loop.p.backlash_rad > 0.0:  # inside its play the joint is free
        held = last_torque if last_torque is not None else [torque_nm] * len(motors)
        rate, torque = loop.servo(cmd, h, phi(), cm.impulses(motors), held, full)
    else:
        rate, _ = loop.step(cmd, h)
        torque = [full] * len(motors)
    rate = rate.tolist()
    cm.set_motors(motors, rate, torque, last_rate, last_torque)
    return rate, torque


def wheel_motors(loop, room, cmd: np.ndarray, h: float, free: np.ndarray, engaged: np.ndarray,
                 angle: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The wheel motors' substep: a wheel inside its play (its servo on) is rolled by the chain (`room.rolling_rates`),
    which closes the play, then the loop holds it; an engaged wheel, or one whose servo is off, moves its gap by the
    motor's rate alone; the motors' angles advance by h rate -> (rates, engaged, angles)."""
    inside = ~(free | engaged)
    rate, engaged = loop.step(cmd, h, room.rolling_rates(inside) if np.count_nonzero(inside) else None)
    return rate, engaged, angle + h * rate


class BodyIO:
    """`poses()`, `reanchor(...)` and `yaw_servo(...)` of one plant, each one compiled call."""

    def __init__(self, bk, fn, bodies, motors, wheels, r_w: float):
        self.K, self.fn, self.r_w = bk, fn, float(r_w)
        h = bk.handle
        self.bodies = np.array([h(b._body) for b in bodies], dtype=np.uint64)  # head, link 1, ..., link n
        self.links = self.bodies[1:].copy()
        self.motors = np.array([h(m._constraint) for m in motors], dtype=np.uint64)
        self.axis = np.array([wh.axis for wh in wheels], dtype=np.int64)
        self.ly = np.array([wh.local[1] for wh in wheels], dtype=float)
        self.active = np.array([-1 if wh.active is None else wh.active for wh in wheels], dtype=np.int64)
        self.joint = np.array([h(wh.joint._constraint) for wh in wheels], dtype=np.uint64)
        self.free_joint = np.array([0 if wh.free is None else h(wh.free._constraint) for wh in wheels], dtype=np.uint64)
        self.ground = np.array([0 if wh.ground is None else h(wh.ground._body) for wh in wheels], dtype=np.uint64)
        self.force_set = np.array([wh.force for wh in wheels], dtype=float)  # the max forces last set
        self.free_set = np.array([wh.free_force for wh in wheels], dtype=float)
        self._force_of, self._force = None, None  # `reanchor`'s limits: the list given, and as an array
        driven = sorted((wh for wh in wheels if wh.active is not None), key=lambda wh: wh.active)  # k = 0 .. n_w - 1
        self.wheel_body = np.array([self.links[wh.axis] for wh in driven], dtype=np.uint64)  # each driven wheel's link
        self.wheel_local = np.array([wh.local for wh in driven], dtype=float).reshape(-1, 2)

    def drives(self, loop) -> bool:
        """Whether `wheel_step` takes the step of the wheel loops `loop` (its compiled loop, with a play)."""
        return loop.compiled and not loop.ideal and loop.p.backlash_rad > 0.0 and loop.rate.size > 0

    def wheel_step(self, loop, cmd: np.ndarray, h: float, free: np.ndarray, engaged: np.ndarray,
                   angle: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`wheel_motors` compiled -> (the motors' rates, engaged, angles)."""
        p = loop.p
        loop.rate, loop.gap, engaged, angle = self.K.wheel_step(
            self.fn, self.wheel_body, self.wheel_local, cmd, loop.rate, loop.gap, free, engaged, angle, loop.k(h),
            float(p.rate_max), float(p.accel_max), h, 0.5 * p.backlash_rad, self.r_w)
        return loop.rate, engaged, angle

    @classmethod
    def make(cls, bodies, motors, wheels, r_w: float) -> BodyIO | None:
        """bodies: head, link 1, ..., link n; motors: the yaw motors; wheels: `WheelContacts.wheels`."""
        loaded = kernels.bodies()
        return None if loaded is None else cls(*loaded, bodies, motors, wheels, r_w)

    def poses(self) -> np.ndarray:
        """(n, 4): (x, y, cos theta, sin theta) of every link's axis (`WheelContacts.poses`)."""
        out = np.empty((self.links.shape[0], 4))
        self.K.poses_into(self.fn, self.links, out)
        return out

    def joint_differences(self) -> tuple[np.ndarray, np.ndarray]:
        """(phi (n,), phi_dot (n,)): the bodies' attitudes' and angular velocities' differences, read now."""
        n = self.motors.shape[0]
        phi, phi_dot = np.empty(n), np.empty(n)
        self.K.joint_differences(self.fn, self.bodies, phi, phi_dot)
        return phi, phi_dot

    def joint_encoders(self, enc) -> list[tuple[float, float]] | None:
        """`enc.read` (hil.world.actuators.Encoders) of every yaw joint, read now, as (angle, rate) pairs; None where
        an angle is not finite (the caller's Python path then reads, and refuses, it)."""
        n = self.motors.shape[0]
        angle, rate = np.empty(n), np.empty(n)
        if not self.K.joint_encoders(self.fn, self.bodies, angle, rate, float(enc.latency), float(enc.q)):
            return None
        return list(zip(angle.tolist(), rate.tolist()))

    def reanchor(self, poses: np.ndarray, force: np.ndarray, ground_rate: np.ndarray, free: np.ndarray) -> None:
        """`WheelContacts.reanchor`: force (K,) mu N_c per contact, ground_rate (n_w,), free (n_w,) bool."""
        if force is not self._force_of:  # the plant's list of limits, as an array once per support solve
            self._force_of, self._force = force, np.asarray(force, dtype=float)
        self.K.reanchor(self.fn, self.axis, self.ly, self.active, self.joint, self.free_joint, self.ground,
                        np.asarray(poses, dtype=float), self._force, ground_rate, free, self.force_set, self.free_set,
                        self.r_w)

    @staticmethod
    def serves(loop, last_torque) -> bool:
        """Whether `yaw_servo` takes the step of `loop` (its compiled servo, with a play, once its motors were set)."""
        return (loop.compiled and not loop.ideal and loop.p.backlash_rad > 0.0 and loop.rate.size > 0
                and loop.motor_angle is not None and last_torque is not None)

    def yaw_servo(self, loop, cmd: np.ndarray, h: float, last_rate: np.ndarray, last_torque: np.ndarray,
                  full: float) -> tuple[np.ndarray, np.ndarray]:
        """`VelocityLoops.servo` of the yaw loops `loop` over the joints read now, the motors set where their rate or
        max force changed -> (the rates, the max forces) given to the motors."""
        p = loop.p
        last_rate, last_torque = np.asarray(last_rate, dtype=float), np.asarray(last_torque, dtype=float)
        loop.rate, loop.gap, loop.motor_angle, rate, torque = self.K.yaw_servo(
            self.fn, self.bodies, self.motors, cmd, loop.rate, loop.gap, loop.motor_angle, last_rate, last_torque,
            loop.k(h), float(p.rate_max), float(p.accel_max), h, 0.5 * p.backlash_rad, 0.005, full)
        return rate, torque
