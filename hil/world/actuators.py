"""The plant's actuators between the node's set-point and the mechanism (`hil.world.plant_params` gives the figures).

VelocityLoops  n rate servos (yaw joints, or wheel motors): the motor rate r follows the command c as a
               first-order loop, dr = clamp(2 pi f_b (c - r) h, +-a_max h), |r| <= rate_max; between the
               motor and the output a play of width b. Wheel motors: the motor-side gap g moves by r h within
               [-b/2, b/2] and the wheel is driven only while the gap is closed (at +-b/2); inside the play
               the wheel rolls freely, and its rolling moves the gap too (by -rolling rate x h): a wheel
               whose motor holds still, rolled by the chain, turns through its play (at most b) and is then
               held by its motor's loop. Yaw servos (`drive`): inside the play (|out - m| < b/2,
               m the motor angle) the joint is free (it moves as the chain on its wheels moves it); at its
               edge the motor drives it at r, and holds it there against outside torques.
Encoders       the output angle and rate as the node reads them: quantised to 2 pi / counts, `latency_s` old
               (to first order: angle - latency rate).
PitchServos    per axis the grip g in [0, 1] (1 grounded): moves towards its request at 1/T, slowed along the
               servo's torque-speed line by the torque N arm its axis' load N needs, stalled at the torque
               limit; the time spent stalled (its node reports PITCH_STALL after stall_fault_s).

Each steps its servos through `hil.world.actuator_kernel` (compiled, one call per step) where `hil.world.kernels`
loaded it; `compiled=False` takes the numpy code below, the reference the kernel equals bit for bit.
"""
from __future__ import annotations

import math
import numpy as np

from hil.world import kernels
from hil.world.plant_params import LoopParams, PitchParams


class VelocityLoops:
    """n velocity-loop actuators sharing one LoopParams. `step(cmd, h)` -> (rate of the motor (n,), engaged
    (n,) bool: the play is closed and the motor drives its output)."""

    def __init__(self, n: int, p: LoopParams, compiled: bool = True):
        self.p = p
        self.K = kernels.get()[1] if compiled else None  # hil.world.actuator_kernel, or None: the numpy code
        self.compiled = self.K is not None
        self.rate = np.zeros(n)  # motor rate [rad/s]
        self.gap = np.zeros(n)  # position of the motor in its play [rad], in [-b/2, b/2]
        self.ideal = math.isinf(p.bandwidth_hz) and math.isinf(p.accel_max) and p.backlash_rad == 0.0
        self.engaged = np.ones(n, dtype=bool)
        self.motor_angle: np.ndarray | None = None  # `drive`: the motor's angle, from the output's at the start

    def step(self, cmd: np.ndarray, h: float, out_rate: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """`out_rate` (n,): the rate the outputs turn at (a wheel rolled by the chain); None: at rest. The gap
        is the motor's angle less its output's: it moves by (r - out_rate) h, so an output turned from
        outside crosses its play and is then held by its motor's loop."""
        p = self.p
        if self.compiled and not self.ideal:
            if self.rate.size == 0:
                return self.rate, self.engaged
            half = 0.5 * p.backlash_rad
            if half == 0.0:
                self.rate = self.K.loop_rate(cmd, self.rate, self.k(h), float(p.rate_max), float(p.accel_max), h)
                return self.rate, self.engaged
            outside = self.rate if out_rate is None else out_rate
            self.rate, self.gap, engaged = self.K.loop_step(cmd, self.rate, self.gap, outside, out_rate is not None,
                                                            self.k(h), float(p.rate_max), float(p.accel_max), h, half)
            return self.rate, engaged
        c = cmd if math.isinf(p.rate_max) else np.minimum(np.maximum(cmd, -p.rate_max), p.rate_max)
        if self.ideal:
            self.rate = np.array(c, dtype=float)
            return self.rate, self.engaged
        if self.rate.size == 0:
            return self.rate, self.engaged
        dr = self.k(h) * (c - self.rate)
        if not math.isinf(p.accel_max):
            a = p.accel_max * h
            dr = np.minimum(np.maximum(dr, -a), a)
        self.rate = self.rate + dr
        half = 0.5 * p.backlash_rad
        if half == 0.0:
            return self.rate, self.engaged
        moved = self.rate if out_rate is None else self.rate - out_rate
        self.gap = np.minimum(np.maximum(self.gap + moved * h, -half), half)
        return self.rate, np.abs(self.gap) >= half * (1.0 - 1e-9)  # crossing the play: the output is free

    def drive(self, output: np.ndarray, stalled: np.ndarray, h: float,
              tau: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
        """A servo whose encoder reads its output (yaw), after `step`: (rate to drive the output at (n,),
        engaged (n,) bool: the gear faces touch). The motor angle m integrates the motor rate; a motor at its
        torque limit (`stalled` (n,) bool) cannot run ahead of its output by more than b/2 (m = out -+ b/2).
        Inside the play (|out - m| < b/2) the output is free; an output pushed beyond it is driven back to the
        play's edge within tau (the motor holds it, up to its torque limit)."""
        half = 0.5 * self.p.backlash_rad
        if self.motor_angle is None:
            self.motor_angle = np.array(output, dtype=float)
        if self.compiled:
            self.motor_angle, rate, engaged = self.K.drive(self.motor_angle, self.rate, output, stalled, h, half, tau)
            return rate, engaged
        r = self.rate
        m = self.motor_angle + r * h
        m = np.where(stalled, np.minimum(np.maximum(m, output - half), output + half), m)
        self.motor_angle = m
        e = output - m
        excess = e - np.minimum(np.maximum(e, -half), half)
        return r - excess / tau, np.abs(e) >= half * (1.0 - 1e-6)

    def servo(self, cmd: np.ndarray, h: float, output: np.ndarray, impulse: list, held: list, full: float,
              tau: float = 0.005) -> tuple[np.ndarray, list]:
        """Servos whose encoders read their outputs (yaw), over one step h: `step` (nothing turns the outputs), each
        motor stalled when its last impulse reached its torque limit (|impulse| >= 0.999 held h > 0: `held` the
        max forces it had), then `drive`. -> (rate to drive the outputs at (n,), the max force for each: `full`
        where the gear faces touch, 0 inside the play)."""
        half = 0.5 * self.p.backlash_rad
        if self.compiled and not self.ideal and half > 0.0 and self.rate.size:
            if self.motor_angle is None:
                self.motor_angle = np.array(output, dtype=float)
            p = self.p
            self.rate, self.gap, self.motor_angle, rate, torque = self.K.servo(
                cmd, self.rate, self.gap, self.motor_angle, output, np.array(impulse, dtype=float),
                np.array(held, dtype=float), self.k(h), float(p.rate_max), float(p.accel_max), h, half, tau, full)
            return rate, torque.tolist()
        self.step(cmd, h)
        stalled = np.array([abs(j) >= 0.999 * f * h > 0.0 for j, f in zip(impulse, held)], dtype=bool)
        rate, touching = self.drive(output, stalled, h, tau)
        return rate, [0.0 if not t else full for t in touching.tolist()]

    def k(self, h: float) -> float:
        """The loop's gain over one step h (1: the rate reaches its command at once)."""
        bw = self.p.bandwidth_hz
        return 1.0 if math.isinf(bw) else min(1.0, 2.0 * math.pi * bw * h)


class Encoders:
    """The readings of n encoders: quantised to 2 pi / counts_per_rev and `latency_s` old, to first order in
    the latency (angle - latency rate; the rate as it is)."""

    def __init__(self, p: LoopParams):
        self.q = 2.0 * math.pi / p.counts_per_rev if p.counts_per_rev else 0.0
        self.latency = float(p.latency_s)

    def read(self, angle, rate) -> tuple[float, float]:
        a = angle - self.latency * rate if self.latency else angle
        return (round(a / self.q) * self.q if self.q else a), rate

    def read_pairs(self, angles: list, rates: list) -> list[tuple[float, float]]:
        """`read` of every (angle, rate) pair at once (Python floats): the same arithmetic, without a call each."""
        lat, q = self.latency, self.q
        if lat and q:
            return [(round((a - lat * r) / q) * q, r) for a, r in zip(angles, rates)]
        read = self.read
        return [read(a, r) for a, r in zip(angles, rates)]


class PitchServos:
    """The pitch of n axes. `grip` (n,) in [0, 1]; `step(req, load, h)` with req (n,) bool (True: lift) and
    the axes' loads [N] (n,) moves it; `stalled_s` (n,): how long each transitioning axis made no progress."""

    def __init__(self, T: np.ndarray, p: PitchParams, compiled: bool = True):
        self.T = np.maximum(np.asarray(T, dtype=float), 1e-9)
        self.p = p
        self.K = kernels.get()[1] if compiled else None  # hil.world.actuator_kernel, or None: the numpy code
        self.compiled = self.K is not None
        self.grip = np.ones(self.T.size)
        self.stalled_s = np.zeros(self.T.size)

    def settled(self, req: np.ndarray) -> np.ndarray:
        return np.where(req, self.grip <= 0.0, self.grip >= 1.0)

    def speed(self, load: np.ndarray) -> np.ndarray:
        """Fraction (n,) of the unloaded speed: 1 - tau / tau_max along the torque-speed line, >= 0."""
        if math.isinf(self.p.torque_nm):
            return np.ones(self.T.size)
        if self.p.torque_nm <= 0.0:
            return np.zeros(self.T.size)
        return np.clip(1.0 - load * self.p.arm_m / self.p.torque_nm, 0.0, 1.0)

    def step(self, req: np.ndarray, load: np.ndarray, h: float) -> bool:
        """Advance h seconds; True when some axis is in transition."""
        if self.compiled:
            moving, self.grip, self.stalled_s = self.K.pitch_step(self.grip, self.stalled_s, self.T, req, load, h,
                                                             float(self.p.arm_m), float(self.p.torque_nm))
            if not moving:
                self.stalled_s[:] = 0.0
            return moving
        moving = ~self.settled(req)
        if not moving.any():
            self.stalled_s[:] = 0.0
            return False
        d = h / self.T * self.speed(load)
        self.grip = np.where(req, np.maximum(self.grip - d, 0.0), np.minimum(self.grip + d, 1.0))
        stuck = moving & (d <= 0.0)
        self.stalled_s = np.where(stuck, self.stalled_s + h, 0.0)
        return True

    def stall_faults(self) -> np.ndarray:
        """Axes (n,) bool whose servo has been stalled for stall_fault_s."""
        return self.stalled_s >= max(self.p.stall_fault_s, 1e-9)
