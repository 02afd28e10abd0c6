"""The actuators' per-substep arithmetic compiled (numba): the velocity loops' rate and play (`VelocityLoops.step`),
the yaw servos' drive of their outputs (`VelocityLoops.drive`) and the pitch servos' grip (`PitchServos.step`).

Each function computes, element by element, what its numpy reference in `hil.world.actuators` computes (the same
operations in the same order; np.minimum / np.maximum as numpy's scalar loop defines them, NaN first), so the results
are equal bit for bit (tests/hil/test_actuator_kernel.py runs both over random command sequences). 8-32 servos
cost numpy a dozen calls of ~1 us each per substep; here one call each.

The functions carry their signatures: numba compiles them (or loads its cache, beside this file) when this module is
imported; scripts/make-test.sh imports it before the tests.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import types as nt

from amrd.control.kernel_lock import CacheLock
from hil.world.support_kernel import CACHE

# held from here to the end of this module: the decorations below compile or load the cache
_cache_lock = CacheLock(__file__).acquire()

F1 = nt.float64[::1]
B1 = nt.boolean[::1]


@numba.njit(nt.float64(nt.float64, nt.float64), cache=CACHE, inline="always")
def npmax(a, b):
    """np.maximum of two floats (NaN propagates)."""
    return a if (a >= b or a != a) else b


@numba.njit(nt.float64(nt.float64, nt.float64), cache=CACHE, inline="always")
def npmin(a, b):
    """np.minimum of two floats (NaN propagates)."""
    return a if (a <= b or a != a) else b


@numba.njit(F1(F1, F1, nt.float64, nt.float64, nt.float64, nt.float64), cache=CACHE, error_model="numpy")
def loop_rate(cmd, rate, k, rate_max, accel_max, h):
    """The motor rates after one step h: the command clamped to +-rate_max (if finite), the change k (c - r)
    clamped to +-accel_max h (if finite)."""
    n = rate.shape[0]
    out = np.empty(n)
    clamp_c = not math.isinf(rate_max)
    clamp_a = not math.isinf(accel_max)
    a = accel_max * h
    for i in range(n):
        c = cmd[i]
        if clamp_c:
            c = npmin(npmax(c, -rate_max), rate_max)
        dr = k * (c - rate[i])
        if clamp_a:
            dr = npmin(npmax(dr, -a), a)
        out[i] = rate[i] + dr
    return out


@numba.njit(nt.Tuple((F1, B1))(F1, F1, nt.boolean, F1, nt.float64, nt.float64), cache=CACHE, error_model="numpy")
def loop_gap(rate, out_rate, has_out, gap, h, half):
    """(the motor's place in its play after moving by (r - out_rate) h, clamped to +-half; engaged: at its edge)."""
    n = rate.shape[0]
    g = np.empty(n)
    engaged = np.empty(n, dtype=np.bool_)
    edge = half * (1.0 - 1e-9)
    for i in range(n):
        moved = rate[i] - out_rate[i] if has_out else rate[i]
        v = npmin(npmax(gap[i] + moved * h, -half), half)
        g[i] = v
        engaged[i] = abs(v) >= edge
    return g, engaged


@numba.njit(nt.Tuple((F1, F1, B1))(F1, F1, F1, B1, nt.float64, nt.float64, nt.float64), cache=CACHE,
            error_model="numpy")
def drive(motor_angle, rate, output, stalled, h, half, tau):
    """(motor angle, rate to drive the output at, engaged) of `VelocityLoops.drive`."""
    n = rate.shape[0]
    m_out = np.empty(n)
    r_out = np.empty(n)
    engaged = np.empty(n, dtype=np.bool_)
    edge = half * (1.0 - 1e-6)
    for i in range(n):
        r = rate[i]
        o = output[i]
        m = motor_angle[i] + r * h
        if stalled[i]:
            m = npmin(npmax(m, o - half), o + half)
        m_out[i] = m
        e = o - m
        excess = e - npmin(npmax(e, -half), half)
        r_out[i] = r - excess / tau
        engaged[i] = abs(e) >= edge
    return m_out, r_out, engaged


@numba.njit(nt.Tuple((F1, F1, B1))(F1, F1, F1, F1, nt.boolean, nt.float64, nt.float64, nt.float64, nt.float64,
                                    nt.float64), cache=CACHE, error_model="numpy")
def loop_step(cmd, rate, gap, out_rate, has_out, k, rate_max, accel_max, h, half):
    """`loop_rate` then `loop_gap` in one call: (rate, gap, engaged)."""
    r = loop_rate(cmd, rate, k, rate_max, accel_max, h)
    g, engaged = loop_gap(r, out_rate, has_out, gap, h, half)
    return r, g, engaged


@numba.njit(nt.Tuple((F1, F1, F1, F1, F1))(F1, F1, F1, F1, F1, F1, F1, nt.float64, nt.float64, nt.float64, nt.float64,
                                           nt.float64, nt.float64, nt.float64), cache=CACHE, error_model="numpy")
def servo(cmd, rate, gap, motor_angle, output, impulse, held, k, rate_max, accel_max, h, half, tau, full):
    """`VelocityLoops.servo`: the loop's step (nothing turns the outputs), each motor stalled when its last impulse
    reached its torque limit (|j| >= 0.999 f h > 0, f its last max force), then `drive`; the torque full where the
    gear faces touch, else 0. -> (rate, gap, motor angle, rate to drive the output at, torque)."""
    r = loop_rate(cmd, rate, k, rate_max, accel_max, h)
    g, _ = loop_gap(r, r, False, gap, h, half)
    n = r.shape[0]
    stalled = np.empty(n, dtype=np.bool_)
    for i in range(n):
        lim = 0.999 * held[i] * h
        stalled[i] = abs(impulse[i]) >= lim and lim > 0.0
    m, r_out, touching = drive(motor_angle, r, output, stalled, h, half, tau)
    torque = np.empty(n)
    for i in range(n):
        torque[i] = full if touching[i] else 0.0
    return r, g, m, r_out, torque


@numba.njit(nt.Tuple((nt.boolean, F1, F1))(F1, F1, F1, B1, F1, nt.float64, nt.float64, nt.float64), cache=CACHE,
            error_model="numpy")
def pitch_step(grip, stalled_s, T, req, load, h, arm, torque):
    """(some axis in transition, grip, stalled time) after one step h of `PitchServos.step`; with no axis in
    transition the arrays are returned as they came (the caller clears the stalled times)."""
    n = grip.shape[0]
    any_moving = False
    for i in range(n):
        settled = grip[i] <= 0.0 if req[i] else grip[i] >= 1.0
        if not settled:
            any_moving = True
    if not any_moving:
        return False, grip, stalled_s
    g_out = np.empty(n)
    s_out = np.empty(n)
    for i in range(n):
        if math.isinf(torque):
            sp = 1.0
        elif torque <= 0.0:
            sp = 0.0
        else:
            sp = npmin(npmax(1.0 - load[i] * arm / torque, 0.0), 1.0)
        d = h / T[i] * sp
        moving = not (grip[i] <= 0.0 if req[i] else grip[i] >= 1.0)
        g_out[i] = npmax(grip[i] - d, 0.0) if req[i] else npmin(grip[i] + d, 1.0)
        s_out[i] = stalled_s[i] + h if (moving and d <= 0.0) else 0.0
    return True, g_out, s_out


_cache_lock.release()  # every compiled function of this module is decorated: the cache is whole
