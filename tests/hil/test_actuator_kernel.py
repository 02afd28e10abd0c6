"""The actuators' compiled steps (hil.world.actuator_kernel) against their numpy reference (hil.world.actuators
with compiled=False): equal bit for bit, step after step, over random commands, loads and parameters."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.world import kernels
from hil.world.actuators import PitchServos, VelocityLoops
from hil.world.plant_params import LoopParams, PitchParams

pytestmark = [pytest.mark.hil, pytest.mark.skipif(kernels.get()[1] is None, reason="AMRD_KERNEL=numpy: no kernels")]

SEEDS = st.integers(0, 2**32 - 1)


def same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def loop_params(rng) -> LoopParams:
    pick = lambda x: x if rng.random() < 0.7 else math.inf  # noqa: E731
    return LoopParams(bandwidth_hz=pick(float(rng.uniform(5.0, 500.0))), accel_max=pick(float(rng.uniform(1.0, 200.0))),
                      rate_max=pick(float(rng.uniform(0.5, 10.0))),
                      backlash_rad=float(rng.choice([0.0, rng.uniform(1e-3, 0.05)])))


@settings(max_examples=60, deadline=None)
@given(SEEDS)
def test_velocity_loops_step_and_drive_equal_the_reference(seed):
    rng = np.random.default_rng(seed)
    n, p, h = int(rng.integers(1, 17)), loop_params(rng), float(rng.choice([1e-3, 2e-3, 1e-4]))
    fast, ref = VelocityLoops(n, p), VelocityLoops(n, p, compiled=False)
    assert fast.compiled and not ref.compiled
    out = rng.normal(0.0, 0.3, n)
    for _ in range(40):
        cmd = rng.normal(0.0, 3.0, n)
        out_rate = rng.normal(0.0, 2.0, n) if rng.random() < 0.5 else None
        for a, b in zip(fast.step(cmd, h, out_rate), ref.step(cmd, h, out_rate)):
            assert same(a, b)
        assert same(fast.gap, ref.gap)
        if p.backlash_rad > 0.0:
            out = out + h * rng.normal(0.0, 1.0, n)
            stalled = rng.random(n) < 0.3
            for a, b in zip(fast.drive(out, stalled, h), ref.drive(out, stalled, h)):
                assert same(a, b)
            assert same(fast.motor_angle, ref.motor_angle)


@settings(max_examples=60, deadline=None)
@given(SEEDS)
def test_pitch_servos_step_equals_the_reference(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 17))
    T = rng.uniform(0.05, 0.5, n)
    p = PitchParams(torque_nm=float(rng.choice([math.inf, 0.0, rng.uniform(0.2, 3.0)])), arm_m=0.05,
                    stall_fault_s=0.1)
    fast, ref = PitchServos(T, p), PitchServos(T, p, compiled=False)
    req = rng.random(n) < 0.5
    for k in range(200):
        if k % 50 == 0:
            req = rng.random(n) < 0.5
        load = rng.uniform(0.0, 60.0, n)
        assert fast.step(req, load, 5e-3) == ref.step(req, load, 5e-3)
        assert same(fast.grip, ref.grip) and same(fast.stalled_s, ref.stalled_s)
        assert same(fast.stall_faults(), ref.stall_faults())


@settings(max_examples=60, deadline=None)
@given(SEEDS)
def test_yaw_servo_step_equals_the_reference(seed):
    """`servo` (step, the stall test on the motors' last impulses, drive, the torques) as one compiled call."""
    rng = np.random.default_rng(seed)
    n, h = int(rng.integers(1, 17)), 1e-3
    p = LoopParams(bandwidth_hz=float(rng.uniform(5.0, 500.0)), accel_max=float(rng.choice([math.inf, 50.0])),
                   rate_max=float(rng.choice([math.inf, 4.0])), backlash_rad=float(rng.uniform(1e-3, 0.05)))
    fast, ref = VelocityLoops(n, p), VelocityLoops(n, p, compiled=False)
    out = rng.normal(0.0, 0.3, n)
    held = [1.5] * n
    for _ in range(40):
        cmd = rng.normal(0.0, 3.0, n)
        out = out + h * rng.normal(0.0, 1.0, n)
        impulse = (rng.normal(0.0, 1.0, n) * 2e-3).tolist()  # around the limit 0.999 * 1.5 N·m * 1 ms
        full = float(rng.choice([0.0, 1.5]))
        (ra, ta), (rb, tb) = fast.servo(cmd, h, out, impulse, held, full), ref.servo(cmd, h, out, impulse, held, full)
        assert same(ra, rb) and ta == tb and all(type(x) is float for x in ta)
        assert same(fast.rate, ref.rate) and same(fast.gap, ref.gap) and same(fast.motor_angle, ref.motor_angle)
        held = ta if any(ta) else [1.5] * n
