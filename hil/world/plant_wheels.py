"""The plant's wheel contacts: one pymunk constraint per wheel, re-anchored at the wheel every substep.

Every axis has two tread contacts at axis_i +- tread/2 e_perp(theta_i); a build's active wheel k is the
contact of axis j_k at lateral offset l_wk (it replaces the tread contact at the same offset). Per contact:
  passive wheel  a GrooveJoint to the static body along the rolling direction e(theta_i), max_bias = 0,
                 max_force = mu N_c (lateral friction only; it rolls freely)
  driven wheel   a PivotJoint to a kinematic "ground" body moving at -r_w rho_dot e(theta_j), max_bias = 0,
                 max_force = mu N_c: lateral grip and traction share one friction circle
  free wheel     a driven wheel whose servo is off: its groove, like a passive wheel's, carries the grip
  unloaded       N_c = 0 (a lifted axis, or the robot fallen): the contact exerts nothing.
N_c is the contact's load (`hil.world.support`); rho_dot the rate of the wheel's motor when its play is closed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amrd.extras import require

pymunk = require("pymunk", "hil", "the HIL plant")

from hil.world.chipmunk import lib as _lib  # the C API (None: the public properties)
from hil.world.chipmunk import angle, set_max_force, velocity_at


@dataclass
class Wheel:
    axis: int
    local: tuple[float, float]  # wheel point in the link's body frame
    active: int | None  # index k of the active wheel, or None for passive
    joint: pymunk.Constraint = None
    ground: pymunk.Body | None = None  # kinematic ground body of a driven wheel
    force: float = -1.0  # max_force last set
    free: pymunk.Constraint | None = None  # driven wheel: the groove used while its servo is off
    free_force: float = 0.0  # max_force last set on `free`


def wheel_layout(build) -> tuple[list[Wheel], list[Wheel]]:
    """(every contact, the active wheels in build order) of a build, without constraints yet."""
    wheels: list[Wheel] = []
    active: list[Wheel] = [None] * build.n_w  # type: ignore[list-item]
    half = 0.5 * build.tread
    for i in range(build.n):
        used = set()
        for k in (k for k in range(build.n_w) if int(build.wheel_axis[k]) == i):
            lw = float(build.l_w[k])
            wh = Wheel(i, (0.0, lw), k)
            wheels.append(wh)
            active[k] = wh
            for o in (half, -half):
                if abs(o - lw) < 1e-6 and o not in used:
                    used.add(o)
                    break
        wheels += [Wheel(i, (0.0, o), None) for o in (half, -half) if o not in used]
    return wheels, active


class WheelContacts:
    """The contacts of `wheel_layout` as pymunk constraints between the links and the ground."""

    def __init__(self, build, space: pymunk.Space, links: list):
        self.r_w = build.r_w
        self.links = links
        self.wheels, self.active = wheel_layout(build)
        self.axis = np.array([wh.axis for wh in self.wheels])
        self.lateral = np.array([wh.local[1] for wh in self.wheels])
        self._handles: list | None = None  # `_reanchor_c`'s per wheel: its fields and C handles
        self.io = None  # the plant's compiled passes (hil.world.body_io.BodyIO), set once the contacts are made
        for wh in self.wheels:
            body = links[wh.axis]
            pw = body.local_to_world(wh.local)
            if wh.active is None:
                j = pymunk.GrooveJoint(space.static_body, body, (pw.x - 1.0, pw.y), (pw.x + 1.0, pw.y), wh.local)
            else:
                wh.ground = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                wh.ground.position = pw
                space.add(wh.ground)
                j = pymunk.PivotJoint(wh.ground, body, (0.0, 0.0), wh.local)
                g = pymunk.GrooveJoint(space.static_body, body, (pw.x - 1.0, pw.y), (pw.x + 1.0, pw.y), wh.local)
                g.max_bias, g.error_bias, g.collide_bodies, g.max_force = 0.0, 1.0, False, 0.0
                wh.free = g
                space.add(g)
            j.max_bias = 0.0
            j.error_bias = 1.0  # no positional correction at all (the joint is re-anchored every substep)
            j.collide_bodies = False
            wh.joint = j
            space.add(j)

    def poses(self) -> list[tuple[float, float, float, float]] | np.ndarray:
        """(x, y, cos theta, sin theta) of every link's axis (`io` set: the same values as an (n, 4) array)."""
        if self.io is not None:
            return self.io.poses()
        out = []
        for body in self.links:
            if _lib is not None:
                a = _lib.cpBodyGetAngle(body._body)
                p = _lib.cpBodyGetPosition(body._body)
                out.append((p.x, p.y, math.cos(a), math.sin(a)))
            else:
                p, a = body.position, body.angle
                out.append((p.x, p.y, math.cos(a), math.sin(a)))
        return out

    def points(self, poses) -> np.ndarray:
        """World contact points (K, 2) from `poses`."""
        return np.array(self.point_list(poses), dtype=float).reshape(-1, 2)

    def point_list(self, poses) -> list[tuple[float, float]]:
        """`points` as Python floats: (x - sin theta l_y, y + cos theta l_y) of each contact at lateral offset l_y."""
        out = []
        for wh in self.wheels:
            x0, y0, c, s = poses[wh.axis]
            ly = wh.local[1]
            out.append((x0 - s * ly, y0 + c * ly))
        return out

    def rolling_rates(self, which: np.ndarray) -> np.ndarray:
        """(n_w,): the rate each active wheel in `which` (n_w,) bool rolls at, from its link's motion at the
        wheel (-v . e(theta) / r_w: the sign of the motor rate that would move it so); 0 for the others."""
        out = np.zeros(len(self.active))
        for k in np.flatnonzero(which).tolist():
            wh = self.active[k]
            body = self.links[wh.axis]
            vx, vy = velocity_at(body, wh.local)
            a = angle(body)
            out[k] = -(vx * math.cos(a) + vy * math.sin(a)) / self.r_w
        return out

    def reanchor(self, poses, force: np.ndarray, ground_rate: np.ndarray, free: np.ndarray) -> None:
        """Move every constraint to its wheel; force (K,) the friction limit mu N_c of each contact,
        ground_rate (n_w,) the rate at which each driven wheel turns the ground, free (n_w,) its servo off."""
        if self.io is not None:  # compiled (hil.world.body_io): the same calls with the same values
            self.io.reanchor(poses, force, ground_rate, free)
            return
        lib = _lib
        force = force.tolist() if isinstance(force, np.ndarray) else force  # Python floats / bools
        ground_rate, free = ground_rate.tolist(), free.tolist()
        if lib is not None:
            self._reanchor_c(poses, force, ground_rate, free)
            return
        for c_i, wh in enumerate(self.wheels):
            x0, y0, c, s = poses[wh.axis]
            ly = wh.local[1]
            x, y = x0 - s * ly, y0 + c * ly
            f = force[c_i]
            if wh.free is not None:  # a driven wheel: its free-rolling groove carries the grip when its servo is off
                fr = free[wh.active]
                fg, f = (f, 0.0) if fr else (0.0, f)
                if fg != wh.free_force:
                    wh.free_force = fg
                    set_max_force(wh.free, fg)
                if fr:
                    if lib is not None:
                        h = wh.free._constraint
                        lib.cpGrooveJointSetGrooveA(h, (x - c, y - s))
                        lib.cpGrooveJointSetGrooveB(h, (x + c, y + s))
                    else:
                        wh.free.groove_a, wh.free.groove_b = (x - c, y - s), (x + c, y + s)
            if f != wh.force:
                wh.force = f
                set_max_force(wh.joint, f)
            if wh.active is None:
                if lib is not None:
                    h = wh.joint._constraint
                    lib.cpGrooveJointSetGrooveA(h, (x - c, y - s))
                    lib.cpGrooveJointSetGrooveB(h, (x + c, y + s))
                else:
                    wh.joint.groove_a = (x - c, y - s)
                    wh.joint.groove_b = (x + c, y + s)
            else:
                v = -self.r_w * ground_rate[wh.active]
                if lib is not None:
                    h = wh.ground._body
                    lib.cpBodySetPosition(h, (x, y))
                    lib.cpBodySetVelocity(h, (v * c, v * s))
                else:
                    wh.ground.position = (x, y)
                    wh.ground.velocity = (v * c, v * s)

    def _reanchor_c(self, poses, force: list, ground_rate: list, free: list) -> None:
        """`reanchor` through the C API, the wheels' handles looked up once."""
        lib = _lib
        if self._handles is None:
            self._handles = [(wh, wh.axis, wh.local[1], wh.active, wh.joint._constraint,
                              None if wh.free is None else wh.free._constraint,
                              None if wh.ground is None else wh.ground._body) for wh in self.wheels]
        groove_a, groove_b = lib.cpGrooveJointSetGrooveA, lib.cpGrooveJointSetGrooveB
        max_force = lib.cpConstraintSetMaxForce
        set_pos, set_vel = lib.cpBodySetPosition, lib.cpBodySetVelocity
        r_w = self.r_w
        for (wh, axis, ly, active, joint, free_joint, ground), f in zip(self._handles, force):
            x0, y0, c, s = poses[axis]
            x, y = x0 - s * ly, y0 + c * ly
            if active is None:  # a passive wheel: its groove along the rolling direction
                if f != wh.force:
                    wh.force = f
                    max_force(joint, f)
                groove_a(joint, (x - c, y - s))
                groove_b(joint, (x + c, y + s))
                continue
            # a driven wheel: its free-rolling groove carries the grip when its servo is off
            fr = free[active]
            fg, f = (f, 0.0) if fr else (0.0, f)
            if fg != wh.free_force:
                wh.free_force = fg
                max_force(free_joint, fg)
            if fr:
                groove_a(free_joint, (x - c, y - s))
                groove_b(free_joint, (x + c, y + s))
            if f != wh.force:
                wh.force = f
                max_force(joint, f)
            v = -r_w * ground_rate[active]
            set_pos(ground, (x, y))
            set_vel(ground, (v * c, v * s))
