"""Chipmunk's C API through pymunk's cffi handle, for the plant's per-substep reads and writes.

pymunk's public properties cost ~2-8 us each (a Python setter that checks and converts); the plant reads and
writes a few dozen of them every 1 ms substep, which made the plant's bookkeeping cost ~10x its physics. These
helpers call the C functions directly, and fall back to the public properties on a pymunk without the handle.
"""
from __future__ import annotations

try:
    from pymunk._chipmunk import lib

    lib.cpBodyGetAngle, lib.cpSimpleMotorSetRate, lib.cpConstraintGetImpulse  # noqa: B018
    lib.cpGrooveJointSetGrooveA, lib.cpBodySetVelocity, lib.cpConstraintSetMaxForce  # noqa: B018
except Exception:  # pragma: no cover - other pymunk versions
    lib = None


def angles(bodies: list) -> list[float]:
    """The angle [rad] of each body."""
    if lib is not None:
        get = lib.cpBodyGetAngle
        return [get(b._body) for b in bodies]
    return [b.angle for b in bodies]


def angular_velocities(bodies: list) -> list[float]:
    if lib is not None:
        get = lib.cpBodyGetAngularVelocity
        return [get(b._body) for b in bodies]
    return [b.angular_velocity for b in bodies]


def joint_differences(bodies: list) -> tuple[list[float], list[float]]:
    """(angles, rates) of the joints between consecutive bodies: each body's attitude and angular velocity less its
    predecessor's."""
    ang, vel = angles(bodies), angular_velocities(bodies)
    return [b - a for a, b in zip(ang, ang[1:])], [b - a for a, b in zip(vel, vel[1:])]


def set_motor_rate(motor, rate: float) -> None:
    if lib is not None:
        lib.cpSimpleMotorSetRate(motor._constraint, rate)
    else:
        motor.rate = rate


def set_max_force(constraint, force: float) -> None:
    if lib is not None:
        lib.cpConstraintSetMaxForce(constraint._constraint, force)
    else:
        constraint.max_force = force


def set_motors(motors: list, rates: list, forces: list, last_rates: list | None, last_forces: list | None) -> None:
    """Each SimpleMotor's rate -rates[i] (chipmunk: b.w - a.w = -rate) and max force forces[i], where it differs from
    last_rates / last_forces (None: every one)."""
    if lib is None:
        for i, m in enumerate(motors):
            if last_rates is None or rates[i] != last_rates[i]:
                m.rate = -rates[i]
            if last_forces is None or forces[i] != last_forces[i]:
                m.max_force = forces[i]
        return
    set_rate, set_force = lib.cpSimpleMotorSetRate, lib.cpConstraintSetMaxForce
    if last_rates is None or last_forces is None:
        for m, r, f in zip(motors, rates, forces):
            set_rate(m._constraint, -r)
            set_force(m._constraint, f)
        return
    for m, r, f, r0, f0 in zip(motors, rates, forces, last_rates, last_forces):
        if r != r0:
            set_rate(m._constraint, -r)
        if f != f0:
            set_force(m._constraint, f)


def impulses(constraints: list) -> list[float]:
    """The impulse each constraint applied in the last substep."""
    if lib is not None:
        get = lib.cpConstraintGetImpulse
        return [get(c._constraint) for c in constraints]
    return [c.impulse for c in constraints]


def velocity_at(body, local: tuple[float, float]) -> tuple[float, float]:
    """The velocity (vx, vy) of `body` at its body-frame point `local` (pymunk's velocity_at_local_point)."""
    if lib is not None:
        v = lib.cpBodyGetVelocityAtLocalPoint(body._body, local)
        return v.x, v.y
    v = body.velocity_at_local_point(local)
    return v.x, v.y


def angle(body) -> float:
    return lib.cpBodyGetAngle(body._body) if lib is not None else body.angle


def position(body) -> tuple[float, float]:
    """(x, y) of a body."""
    if lib is not None:
        p = lib.cpBodyGetPosition(body._body)
        return p.x, p.y
    p = body.position
    return p.x, p.y


def pose(body) -> tuple[float, float, float]:
    """(x, y, angle) of a body."""
    if lib is not None:
        p = lib.cpBodyGetPosition(body._body)
        return p.x, p.y, lib.cpBodyGetAngle(body._body)
    p = body.position
    return p.x, p.y, body.angle
