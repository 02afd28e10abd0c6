"""The plant's per-substep reads and writes of chipmunk's bodies and constraints in compiled loops (numba).

Every substep the plant reads the links' poses, the yaw joints' angles and the yaw motors' impulses, and writes the
yaw motors' rates and torques and every wheel constraint's anchors: ~40 calls of chipmunk's C API at n8, ~80 at n16,
each ~0.5-1 us through cffi (`hil.world.chipmunk`). Here each of those passes is one compiled loop that calls the same
C functions (their addresses taken from pymunk's cffi module at run time, passed in as a table `fn`), in the same order,
with the same arguments, computed by the same IEEE operations as the Python code it replaces (`WheelContacts.poses`,
`WheelContacts.reanchor`, the yaw servos' step of `Plant`): the same state of the simulation, bit for bit.

A cpVect argument or result (a struct of two doubles, by value) is passed as the C ABI of x86-64 (System V) and
AArch64 passes it: in two floating-point registers, as two double arguments; a cpVect result is returned in the same
two registers. `usable()` checks on a scratch body and joint, once per process, that the compiled calls read and write
what the cffi calls read and write; where they do not (another ABI, another pymunk) the plant keeps its Python code.
"""
from __future__ import annotations

import math
import platform

import numba
import numpy as np
from llvmlite import ir
from numba import types as nt
from numba.extending import intrinsic

from amrd.control.kernel_lock import CacheLock
from hil.world.support_kernel import CACHE
from hil.world import actuator_kernel as AK

# held from here to the end of this module: the decorations below compile or load the cache
_cache_lock = CacheLock(__file__).acquire()

#: the C functions of the table `fn`, by index
NAMES = ("cpBodyGetAngle", "cpBodyGetPosition", "cpConstraintGetImpulse", "cpSimpleMotorSetRate",
         "cpConstraintSetMaxForce", "cpGrooveJointSetGrooveA", "cpGrooveJointSetGrooveB", "cpBodySetPosition",
         "cpBodySetVelocity", "cpBodyGetAngularVelocity", "cpBodyGetVelocityAtLocalPoint")
GET_ANGLE, GET_POSITION, GET_IMPULSE, SET_RATE, SET_MAX_FORCE, GROOVE_A, GROOVE_B, SET_POSITION, SET_VELOCITY = range(9)
GET_ANGULAR_VELOCITY, VELOCITY_AT = 9, 10

F1 = nt.float64[::1]
F2 = nt.float64[:, ::1]
B1 = nt.boolean[::1]
I1 = nt.int64[::1]
U1 = nt.uint64[::1]
_F = nt.float64
_P = ir.IntType(8).as_pointer()
_D = ir.DoubleType()


def _fn(builder, addr, ret, args):
    return builder.inttoptr(addr, ir.FunctionType(ret, args).as_pointer())


@intrinsic
def c_get(typingctx, fn, h):
    """double fn(void *h)."""
    def codegen(context, builder, sig, args):
        return builder.call(_fn(builder, args[0], _D, [_P]), [builder.inttoptr(args[1], _P)])
    return _F(nt.uint64, nt.uint64), codegen


@intrinsic
def c_get_vect(typingctx, fn, h):
    """cpVect fn(void *h) -> (x, y)."""
    def codegen(context, builder, sig, args):
        r = builder.call(_fn(builder, args[0], ir.LiteralStructType([_D, _D]), [_P]), [builder.inttoptr(args[1], _P)])
        return context.make_tuple(builder, sig.return_type, [builder.extract_value(r, 0), builder.extract_value(r, 1)])
    return nt.UniTuple(_F, 2)(nt.uint64, nt.uint64), codegen


@intrinsic
def c_set(typingctx, fn, h, x):
    """void fn(void *h, double x)."""
    def codegen(context, builder, sig, args):
        builder.call(_fn(builder, args[0], ir.VoidType(), [_P, _D]), [builder.inttoptr(args[1], _P), args[2]])
        return context.get_dummy_value()
    return nt.void(nt.uint64, nt.uint64, _F), codegen


@intrinsic
def c_set_vect(typingctx, fn, h, x, y):
    """void fn(void *h, cpVect (x, y))."""
    def codegen(context, builder, sig, args):
        builder.call(_fn(builder, args[0], ir.VoidType(), [_P, _D, _D]),
                     [builder.inttoptr(args[1], _P), args[2], args[3]])
        return context.get_dummy_value()
    return nt.void(nt.uint64, nt.uint64, _F, _F), codegen


@intrinsic
def c_vect_at(typingctx, fn, h, x, y):
    """cpVect fn(void *h, cpVect (x, y)) -> (x, y)."""
    def codegen(context, builder, sig, args):
        f = _fn(builder, args[0], ir.LiteralStructType([_D, _D]), [_P, _D, _D])
        r = builder.call(f, [builder.inttoptr(args[1], _P), args[2], args[3]])
        return context.make_tuple(builder, sig.return_type, [builder.extract_value(r, 0), builder.extract_value(r, 1)])
    return nt.UniTuple(_F, 2)(nt.uint64, nt.uint64, _F, _F), codegen


@numba.njit(nt.void(U1, U1, F2), cache=CACHE)
def poses_into(fn, links, out):
    """`WheelContacts.poses` into out (n, 4): (x, y, cos theta, sin theta) of each link's axis."""
    for i in range(links.shape[0]):
        a = c_get(fn[GET_ANGLE], links[i])
        x, y = c_get_vect(fn[GET_POSITION], links[i])
        out[i, 0] = x
        out[i, 1] = y
        out[i, 2] = math.cos(a)
        out[i, 3] = math.sin(a)


@numba.njit(nt.void(U1, U1, F1, F1), cache=CACHE)
def joint_differences(fn, bodies, phi, phi_dot):
    """Each yaw joint's angle and rate as the differences of its two bodies' attitudes and angular velocities (`Plant.
    joint_encoders`' inputs, `Plant.phi`) into phi, phi_dot (n,)."""
    a0 = c_get(fn[GET_ANGLE], bodies[0])
    w0 = c_get(fn[GET_ANGULAR_VELOCITY], bodies[0])
    for i in range(phi.shape[0]):
        a = c_get(fn[GET_ANGLE], bodies[i + 1])
        w = c_get(fn[GET_ANGULAR_VELOCITY], bodies[i + 1])
        phi[i] = a - a0
        phi_dot[i] = w - w0
        a0 = a
        w0 = w


@numba.njit(nt.boolean(U1, U1, F1, F1, _F, _F), cache=CACHE, error_model="numpy")
def joint_encoders(fn, bodies, angle, rate, latency, q):
    """`Encoders.read` of every yaw joint (`joint_differences`) into angle, rate (n,): the angle latency x rate
    earlier (latency != 0), quantised to q (q != 0: rint's half-even integer as Python's round gives it, times q)
    -> whether every angle is finite (else the caller reads them through Python, whose round refuses a NaN or an
    infinity)."""
    joint_differences(fn, bodies, angle, rate)
    finite = True
    for i in range(angle.shape[0]):
        a = angle[i] - latency * rate[i] if latency != 0.0 else angle[i]
        if q != 0.0:
            if not math.isfinite(a / q):
                finite = False
            a = (np.rint(a / q) + 0.0) * q  # + 0.0: Python's round gives the integer 0, never a -0.0
        angle[i] = a
    return finite


@numba.njit(nt.void(U1, I1, F1, I1, U1, U1, U1, F2, F1, F1, B1, F1, F1, _F), cache=CACHE)
def reanchor(fn, axis, ly, active, joint, free_joint, ground, poses, force, ground_rate, free, force_set, free_set,
             r_w):
    """`WheelContacts._reanchor_c` over the contacts: axis, lateral offset, active wheel (-1 passive), the handles of
    its joint, free-rolling groove and ground body (0: none); force_set / free_set the max forces last set (updated)."""
    for w in range(axis.shape[0]):
        ax = axis[w]
        x0 = poses[ax, 0]
        y0 = poses[ax, 1]
        c = poses[ax, 2]
        s = poses[ax, 3]
        l = ly[w]
        x = x0 - s * l
        y = y0 + c * l
        f = force[w]
        k = active[w]
        if k < 0:  # a passive wheel: its groove along the rolling direction
            if f != force_set[w]:
                force_set[w] = f
                c_set(fn[SET_MAX_FORCE], joint[w], f)
            c_set_vect(fn[GROOVE_A], joint[w], x - c, y - s)
            c_set_vect(fn[GROOVE_B], joint[w], x + c, y + s)
            continue
        fr = free[k]  # a driven wheel: its free-rolling groove carries the grip when its servo is off
        fg = f if fr else 0.0
        if fr:
            f = 0.0
        if fg != free_set[w]:
            free_set[w] = fg
            c_set(fn[SET_MAX_FORCE], free_joint[w], fg)
        if fr:
            c_set_vect(fn[GROOVE_A], free_joint[w], x - c, y - s)
            c_set_vect(fn[GROOVE_B], free_joint[w], x + c, y + s)
        if f != force_set[w]:
            force_set[w] = f
            c_set(fn[SET_MAX_FORCE], joint[w], f)
        v = -r_w * ground_rate[k]
        c_set_vect(fn[SET_POSITION], ground[w], x, y)
        c_set_vect(fn[SET_VELOCITY], ground[w], v * c, v * s)


@numba.njit(nt.Tuple((F1, F1, F1, F1, F1))(U1, U1, U1, F1, F1, F1, F1, F1, F1, _F, _F, _F, _F, _F, _F, _F),
            cache=CACHE, error_model="numpy")
def yaw_servo(fn, bodies, motors, cmd, rate, gap, motor_angle, last_rate, last_torque, k, rate_max, accel_max, h, half,
              tau, full):
    """The yaw servos' substep of `Plant._actuate` (play > 0): the joints' angles phi (the bodies' attitudes'
    differences) and the motors' last impulses read, `actuator_kernel.servo` with the last torques as the held forces,
    each motor's rate (-rate) and max force set where it differs from the last -> servo's (rate, gap, motor angle,
    rate to drive the output at, torque)."""
    n = motors.shape[0]
    out = np.empty(n)
    impulse = np.empty(n)
    prev = c_get(fn[GET_ANGLE], bodies[0])
    for i in range(n):
        a = c_get(fn[GET_ANGLE], bodies[i + 1])
        out[i] = a - prev
        prev = a
    for i in range(n):
        impulse[i] = c_get(fn[GET_IMPULSE], motors[i])
    r, g, m, r_out, torque = AK.servo(cmd, rate, gap, motor_angle, out, impulse, last_torque, k, rate_max, accel_max,
                                      h, half, tau, full)
    for i in range(n):
        if r_out[i] != last_rate[i]:
            c_set(fn[SET_RATE], motors[i], -r_out[i])
        if torque[i] != last_torque[i]:
            c_set(fn[SET_MAX_FORCE], motors[i], torque[i])
    return r, g, m, r_out, torque


@numba.njit(nt.Tuple((F1, F1, B1, F1))(U1, U1, F2, F1, F1, F1, B1, B1, F1, _F, _F, _F, _F, _F, _F), cache=CACHE,
            error_model="numpy")
def wheel_step(fn, body_of, local, cmd, rate, gap, free, engaged, angle, k, rate_max, accel_max, h, half, r_w):
    """The wheel motors' substep of `Plant._actuate` (play > 0): a wheel inside its play with its servo on (neither
    free nor engaged) rolled at its link's rate at the wheel (`WheelContacts.rolling_rates`: -v . e(theta) / r_w, v
    read at the wheel's point `local` of its link `body_of`), `actuator_kernel.loop_step` with those rates (none inside:
    the loop's own), the motor angles advanced by h rate -> (rate, gap, engaged, angle)."""
    n = rate.shape[0]
    out = np.zeros(n)
    has_out = False
    for j in range(n):
        if not (free[j] or engaged[j]):
            has_out = True
            vx, vy = c_vect_at(fn[VELOCITY_AT], body_of[j], local[j, 0], local[j, 1])
            a = c_get(fn[GET_ANGLE], body_of[j])
            out[j] = -(vx * math.cos(a) + vy * math.sin(a)) / r_w
    r, g, e = AK.loop_step(cmd, rate, gap, out if has_out else rate, has_out, k, rate_max, accel_max, h, half)
    moved = np.empty(n)
    for j in range(n):
        moved[j] = angle[j] + h * r[j]
    return r, g, e, moved


@numba.njit(nt.UniTuple(_F, 3)(U1, nt.uint64, nt.uint64, _F, _F), cache=CACHE)
def probe(fn, body, groove, x, y):
    """Write (x, y) as a body's position and groove's anchor A, read the body's position and angle back."""
    c_set_vect(fn[SET_POSITION], body, x, y)
    c_set_vect(fn[GROOVE_A], groove, y, x)
    px, py = c_get_vect(fn[GET_POSITION], body)
    return px, py, c_get(fn[GET_ANGLE], body)


_cache_lock.release()  # every compiled function of this module is decorated: the cache is whole


def handle(cdata) -> int:
    """The address of a cffi pointer (a body's `_body`, a constraint's `_constraint`) as the table's integer."""
    from pymunk._chipmunk import ffi

    return int(ffi.cast("uintptr_t", cdata))


_table: list = []  # the one `table()` of this process


def table() -> np.ndarray | None:
    """The C functions' addresses (uint64, NAMES' order) once the compiled calls were checked on a scratch body and
    joint (`probe`) against cffi's; None where they differ or the platform's ABI is not one this module knows."""
    if not _table:
        _table.append(_checked_table())
    return _table[0]


def _checked_table() -> np.ndarray | None:
    if platform.machine().lower() not in ("x86_64", "amd64", "aarch64", "arm64") or platform.system() != "Linux":
        return None
    import pymunk
    from pymunk._chipmunk import ffi, lib

    fn = np.array([int(ffi.cast("uintptr_t", ffi.addressof(lib, name))) for name in NAMES], dtype=np.uint64)
    body = pymunk.Body(1.0, 1.0)
    body.angle = 0.375
    groove = pymunk.GrooveJoint(pymunk.Body(body_type=pymunk.Body.STATIC), body, (0.0, 0.0), (1.0, 0.0), (0.0, 0.0))
    x, y, a = probe(fn, handle(body._body), handle(groove._constraint), 1.25, -2.5)
    ga = lib.cpGrooveJointGetGrooveA(groove._constraint)
    p = lib.cpBodyGetPosition(body._body)
    ok = (x, y, a) == (1.25, -2.5, 0.375) and (p.x, p.y) == (1.25, -2.5) and (ga.x, ga.y) == (-2.5, 1.25)
    return fn if ok else None
