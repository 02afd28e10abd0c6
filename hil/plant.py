"""The HIL plant: a top-down 2-D pymunk model of the articulated mobile robot.

Bodies (docs/design.md §Model geometry, 0-based indices):
  head   from p_h to joint_1 (length l), body frame origin at p_h, local +x along e(theta_h);
  link i from joint_i to joint_{i+1} (length 2 l), body frame origin at axis_i, local +x along e(theta_i).
The body angle of every pymunk body is its attitude theta (so theta_h = head.angle, phi_i = link_i.angle -
link_{i-1}.angle). Yaw joints are PivotJoints at joint_i, driven by a SimpleMotor (rate servo, max_force =
torque limit) and bounded by a RotaryLimitJoint at the build's joint_angle.

Wheels: every axis has two wheel contacts at axis_i +- tread/2 e_perp(theta_i). A build's active wheel k is
the contact of axis j_k at lateral offset l_wk (it need not coincide with a tread contact; if it does, it
replaces it). Per grounded contact:
  passive wheel  a GrooveJoint to the static body along the rolling direction e(theta_i), re-anchored at the
                 wheel every substep, max_bias = 0, max_force = grip * mu * N  (lateral friction only; rolls freely)
  driven wheel   a PivotJoint to a per-wheel kinematic "ground" body that moves at -r_w rho_dot e(theta_j),
                 re-anchored every substep, max_bias = 0, max_force = grip * mu * N. Chipmunk clamps a pivot's
                 impulse by its norm, so lateral grip and traction share one friction circle.
  free wheel     a driven wheel whose servo is off (its node disabled by command, PRE_OPERATIONAL): its pivot
                 exerts nothing and a groove joint like a passive wheel's carries the grip (rolls freely)
  lifted wheel   max_force = 0 (exerts nothing).
N is the static load on the axis (lever rule along the chain over the axes that are not fully lifted), split
between the axis' two contacts. Pitch: per axis a lift request and a transition time (the build's
limits.pitch_transition_s unless PlantParams overrides it) during which the grip factor fades linearly
1 -> 0 (lifting) or 0 -> 1 (lowering).

Wheel motors are ideal rate servos: the encoder rate is the commanded rate (within the build's wheel_rate
limit), the encoder angle its integral; the difference with the ground speed is recorded as slip.

Obstacles are kinematic circle bodies moving at constant velocity (optionally repeating their pass, and
teleported by the `jump` fault). The links carry Segment shapes so that a colliding obstacle really pushes
the robot. Ground truth (`truth()`) is independent of the daemon.

Deterministic: no randomness; the same sequence of commands gives the same trajectory.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from amrd.extras import require

pymunk = require("pymunk", "hil", "the HIL plant")

from amrd.config import Build
from amrd.model.kinematics import axis_points, joint_points
from amrd.model.stability import stability_margin

try:  # fast path: chipmunk's C API through pymunk's cffi handle (the public properties cost ~2 us each)
    from pymunk._chipmunk import lib as _lib

    _lib.cpBodyGetAngle, _lib.cpGrooveJointSetGrooveA, _lib.cpBodySetVelocity  # noqa: B018
except Exception:  # pragma: no cover - other pymunk versions
    _lib = None

G = 9.81
GROUNDED, LIFTING, LIFTED, LOWERING = "grounded", "lifting", "lifted", "lowering"
_ROBOT_CAT = 0b01
_OBST_CAT = 0b10


@dataclass
class PlantParams:
    mu: float = 0.8
    substep_hz: float = 1000.0
    iterations: int = 20
    yaw_torque_nm: float = 3.0
    pitch_transition_s: float | None = None  # None: the build's limits.pitch_transition_s
    pitch_transition_axis: dict = field(default_factory=dict)  # 0-based axis -> its own transition time [s]
    min_body_mass_kg: float = 0.02  # a massless head (head_kg = 0) still needs a dynamic body
    link_radius_m: float = 0.0  # collision shape radius of the links (0 = the centre line)
    physical_obstacles: bool = True


@dataclass
class ObstacleSpec:
    id: str
    p0: tuple[float, float]
    vel: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.03
    t0: float = 0.0  # time at which the obstacle is at p0
    repeat_s: float | None = None  # restart the pass every repeat_s seconds (soak), following the robot
    track: object = None  # an amrd.obstacle_paths.Track with points: the body follows track.at(motion time)


@dataclass
class _Wheel:
    axis: int
    local: tuple[float, float]  # wheel point in the link's body frame
    active: int | None  # index k of the active wheel, or None for passive
    joint: pymunk.Constraint = None
    ground: pymunk.Body | None = None  # kinematic ground body of a driven wheel
    force: float = -1.0  # max_force last set
    free: pymunk.Constraint | None = None  # driven wheel: the groove used while its servo is off


@dataclass
class Truth:
    """One ground-truth sample of the plant."""

    t: float
    w: np.ndarray  # (3,)
    phi: np.ndarray  # (n,)
    lifted: np.ndarray  # (n,) bool: axes not fully supporting (grip < 0.5)
    margin: float  # stability margin [m] of the true state with the true support
    clearance: float  # min distance obstacle centre -> link centre line, minus obstacle radius [m]
    obstacles: np.ndarray  # (k, 2)


class Plant:
    """pymunk model of the robot and its obstacles. Commands: `set_yaw_rate`, `set_wheel_rate`, `set_lift`;
    `step(dt)` advances dt in substeps; readback: `encoders()`, `pitch_state(i)`; ground truth: `truth()`."""

    def __init__(self, build: Build, params: PlantParams | None = None, w0=(0.0, 0.0, math.pi), phi0=None,
                 obstacles: list[ObstacleSpec] | tuple = ()):
        self.build = b = build
        self.p = params or PlantParams()
        self.pitch_transition_s = float(b.pitch_transition_s if self.p.pitch_transition_s is None
                                        else self.p.pitch_transition_s)
        self.pitch_T = np.full(b.n, self.pitch_transition_s)  # per axis (a slow servo: pitch_transition_axis)
        for i, T in self.p.pitch_transition_axis.items():
            self.pitch_T[int(i)] = float(T)
        self.pitch_T = np.maximum(self.pitch_T, 1e-9)
        n, l = b.n, b.l
        self.n = n
        self.t = 0.0
        self.space = sp = pymunk.Space()
        sp.gravity = (0.0, 0.0)
        sp.iterations = int(self.p.iterations)
        sp.damping = 1.0
        w0 = np.asarray(w0, dtype=float)
        phi0 = np.zeros(n) if phi0 is None else np.asarray(phi0, dtype=float)
        self.w0 = w0.copy()
        th = w0[2] + np.cumsum(phi0)
        ax = axis_points(b, w0, phi0)
        robot_filter = pymunk.ShapeFilter(group=1, categories=_ROBOT_CAT, mask=_OBST_CAT)

        # head: origin p_h, CoG at l/2 along e(theta_h)
        mh = max(b.head_mass, self.p.min_body_mass_kg)
        self.head = pymunk.Body(mh, mh * l * l / 12.0 + mh * 0.0)
        self.head.center_of_gravity = (0.5 * l, 0.0)
        self.head.angle = float(w0[2])  # angle first: chipmunk rotates about the CoG
        self.head.position = (float(w0[0]), float(w0[1]))
        sp.add(self.head)
        hs = pymunk.Segment(self.head, (0.0, 0.0), (l, 0.0), self.p.link_radius_m)
        hs.filter = robot_filter
        sp.add(hs)
        self.links: list[pymunk.Body] = []
        self.motors: list[pymunk.SimpleMotor] = []
        prev, prev_joint_local = self.head, (l, 0.0)
        for i in range(n):
            m = max(float(b.seg_mass[i]), self.p.min_body_mass_kg)
            L2 = 2.0 * l
            body = pymunk.Body(m, m * L2 * L2 / 12.0 + m * b.cog_offset ** 2)
            body.center_of_gravity = (-b.cog_offset, 0.0)
            body.angle = float(th[i])
            body.position = (float(ax[i, 0]), float(ax[i, 1]))
            sp.add(body)
            seg = pymunk.Segment(body, (-l, 0.0), (l, 0.0), self.p.link_radius_m)
            seg.filter = robot_filter
            sp.add(seg)
            pj = pymunk.PivotJoint(prev, body, prev_joint_local, (-l, 0.0))
            pj.collide_bodies = False
            mot = pymunk.SimpleMotor(prev, body, 0.0)
            mot.max_force = float(self.p.yaw_torque_nm)
            lim = pymunk.RotaryLimitJoint(prev, body, -b.joint_angle_max, b.joint_angle_max)
            sp.add(pj, mot, lim)
            self.links.append(body)
            self.motors.append(mot)
            prev, prev_joint_local = body, (l, 0.0)

        # wheels: tread contacts, an active wheel replacing the contact at (nearly) the same offset
        self.wheels: list[_Wheel] = []
        self.active_wheels: list[_Wheel] = [None] * b.n_w  # type: ignore[list-item]
        half = 0.5 * b.tread
        for i in range(n):
            ks = [k for k in range(b.n_w) if int(b.wheel_axis[k]) == i]
            offsets = [half, -half]
            used = set()
            for k in ks:
                lw = float(b.l_w[k])
                wh = _Wheel(i, (0.0, lw), k)
                self.wheels.append(wh)
                self.active_wheels[k] = wh
                for o in offsets:
                    if abs(o - lw) < 1e-6 and o not in used:
                        used.add(o)
                        break
            for o in offsets:
                if o not in used:
                    self.wheels.append(_Wheel(i, (0.0, o), None))
        for wh in self.wheels:
            body = self.links[wh.axis]
            pw = body.local_to_world(wh.local)
            if wh.active is None:
                j = pymunk.GrooveJoint(sp.static_body, body, (pw.x - 1.0, pw.y), (pw.x + 1.0, pw.y), wh.local)
            else:
                wh.ground = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                wh.ground.position = pw
                sp.add(wh.ground)
                j = pymunk.PivotJoint(wh.ground, body, (0.0, 0.0), wh.local)
                g = pymunk.GrooveJoint(sp.static_body, body, (pw.x - 1.0, pw.y), (pw.x + 1.0, pw.y), wh.local)
                g.max_bias, g.error_bias, g.collide_bodies, g.max_force = 0.0, 1.0, False, 0.0
                wh.free = g
                sp.add(g)
            j.max_bias = 0.0
            j.error_bias = 1.0  # no positional correction at all (the joint is re-anchored every substep)
            j.collide_bodies = False
            wh.joint = j
            sp.add(j)

        # actuators and pitch
        self.yaw_cmd = np.zeros(n)
        self.wheel_cmd = np.zeros(b.n_w)
        self.wheel_angle = np.zeros(b.n_w)
        self.lift_req = np.zeros(n, dtype=bool)
        self.wheel_free = np.zeros(b.n_w, dtype=bool)  # a wheel whose servo is off rolls freely
        self.grip = np.ones(n)
        self._loads = {}
        self._axis_load = self._loads_for(np.ones(n, dtype=bool))

        # obstacles
        self.obstacle_specs = list(obstacles)
        self.obstacles: list[pymunk.Body] = []
        self._obst_origin: list[np.ndarray] = []
        self._obst_pass_start: list[float] = []
        self.contacts = 0  # physical contact begin events
        self.track_origin: float | None = None  # plant time of the motion's start; None: tracks held at t = 0
        for o in self.obstacle_specs:
            ob = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            if o.track is not None:
                p = o.track.at(0.0)[0]
                ob.position = (float(p[0]), float(p[1]))
            else:
                ob.position = (o.p0[0] + o.vel[0] * (0.0 - o.t0), o.p0[1] + o.vel[1] * (0.0 - o.t0))
                ob.velocity = tuple(o.vel)
            sp.add(ob)
            if self.p.physical_obstacles:
                c = pymunk.Circle(ob, o.radius)
                c.filter = pymunk.ShapeFilter(categories=_OBST_CAT, mask=_ROBOT_CAT)
                c.collision_type = 2
                c.friction = 0.3
                sp.add(c)
            self.obstacles.append(ob)
            self._obst_origin.append(np.array(ob.position, dtype=float) if o.track is not None else np.array(o.p0, dtype=float))
            self._obst_pass_start.append(0.0)
        self._obst_origin_track = [o.copy() for o in self._obst_origin]
        if self.p.physical_obstacles and self.obstacle_specs:
            sp.on_collision(2, None, begin=self._on_contact)

        # slip accumulators (grounded wheels, grip >= 0.5): the whole run, and since the last `take_slip_sample`
        self.slip = {"lateral_m": 0.0, "rolling_m": 0.0, "travel_m": 0.0, "lat_speed_max": 0.0}
        self._sample = self._empty_sample()
        self._dt = 1.0 / float(self.p.substep_hz)
        self._reanchor()

    # ------------------------------------------------------------------ commands
    def set_yaw_rate(self, i: int, rate: float) -> None:
        self.yaw_cmd[i] = float(rate)

    def set_wheel_rate(self, k: int, rate: float) -> None:
        lim = self.build.wheel_rate_max
        self.wheel_cmd[k] = min(max(float(rate), -lim), lim)

    def set_wheel_free(self, k: int, free: bool) -> None:
        """Wheel k's servo off (its node disabled by command): it rolls like a passive wheel."""
        self.wheel_free[k] = bool(free)

    def set_lift(self, i: int, lifted: bool) -> None:
        self.lift_req[i] = bool(lifted)

    def stop(self) -> None:
        self.yaw_cmd[:] = 0.0
        self.wheel_cmd[:] = 0.0

    # ------------------------------------------------------------------ readback
    def phi(self) -> np.ndarray:
        a = np.array([self.head.angle] + [b.angle for b in self.links])
        return np.diff(a)

    def phi_dot(self) -> np.ndarray:
        a = np.array([self.head.angular_velocity] + [b.angular_velocity for b in self.links])
        return np.diff(a)

    def w(self) -> np.ndarray:
        return np.array([self.head.position.x, self.head.position.y, self.head.angle])

    def encoders(self, i: int):
        """(yaw, yaw_rate) of yaw joint i."""
        a, b = (self.head if i == 0 else self.links[i - 1]), self.links[i]
        return b.angle - a.angle, b.angular_velocity - a.angular_velocity

    def pitch_state(self, i: int) -> str:
        g, req = self.grip[i], self.lift_req[i]
        if req:
            return LIFTED if g <= 0.0 else LIFTING
        return GROUNDED if g >= 1.0 else LOWERING

    def obstacle_positions(self) -> np.ndarray:
        if not self.obstacles:
            return np.zeros((0, 2))
        return np.array([[o.position.x, o.position.y] for o in self.obstacles])

    def obstacle_velocities(self) -> np.ndarray:
        if not self.obstacles:
            return np.zeros((0, 2))
        return np.array([[o.velocity.x, o.velocity.y] for o in self.obstacles])

    def obstacle_radii(self) -> np.ndarray:
        return np.array([o.radius for o in self.obstacle_specs])

    # ------------------------------------------------------------------ faults
    def jump_obstacle(self, idx: int, dp) -> None:
        ob = self.obstacles[idx]
        ob.position = (ob.position.x + float(dp[0]), ob.position.y + float(dp[1]))
        self._obst_origin[idx] = self._obst_origin[idx] + np.asarray(dp, dtype=float)
        self.space.reindex_shapes_for_body(ob)

    # ------------------------------------------------------------------ physics
    def _on_contact(self, arbiter, space, data):
        self.contacts += 1

    def _loads_for(self, support: np.ndarray) -> np.ndarray:
        """Static load [N] on each axis; lever rule along the chain over the supporting axes."""
        key = tuple(bool(x) for x in support)
        if key in self._loads:
            return self._loads[key]
        b = self.build
        l = b.l
        pos_axes = 2.0 * l * (np.arange(b.n) + 1.0)  # arc length of axis i from p_h
        masses = [(0.5 * l, b.head_mass)] + [(pos_axes[i] - b.cog_offset, float(b.seg_mass[i])) for i in range(b.n)]
        sup = np.flatnonzero(support)
        load = np.zeros(b.n)
        if sup.size:
            ps = pos_axes[sup]
            for x, m in masses:
                j = np.searchsorted(ps, x)
                if j == 0:
                    load[sup[0]] += m
                elif j >= sup.size:
                    load[sup[-1]] += m
                else:
                    a, c = ps[j - 1], ps[j]
                    f = (x - a) / (c - a)
                    load[sup[j - 1]] += m * (1.0 - f)
                    load[sup[j]] += m * f
        load *= G
        self._loads[key] = load
        return load

    def _update_pitch(self, dt: float) -> None:
        step = dt / self.pitch_T
        settled = np.where(self.lift_req, self.grip <= 0.0, self.grip >= 1.0)
        if not settled.all():  # some axis is in transition
            self._sample["transition"] = True
            self.grip = np.where(self.lift_req, np.maximum(self.grip - step, 0.0), np.minimum(self.grip + step, 1.0))
            self._axis_load = self._loads_for(self.grip > 0.0)

    def _reanchor(self) -> None:
        """Move every wheel constraint to its wheel, along the link's current rolling direction."""
        mu = self.p.mu
        r_w = self.build.r_w
        grip, load = self.grip, self._axis_load
        lib = _lib
        poses = []
        for body in self.links:
            if lib is not None:
                a = lib.cpBodyGetAngle(body._body)
                p = lib.cpBodyGetPosition(body._body)
                poses.append((p.x, p.y, math.cos(a), math.sin(a)))
            else:
                p, a = body.position, body.angle
                poses.append((p.x, p.y, math.cos(a), math.sin(a)))
        self._poses = poses
        for wh in self.wheels:
            x0, y0, c, s = poses[wh.axis]
            ly = wh.local[1]
            x, y = x0 - s * ly, y0 + c * ly
            f = grip[wh.axis] * mu * 0.5 * load[wh.axis]
            if wh.free is not None:  # a driven wheel: its free-rolling groove carries the grip when its servo is off
                free = bool(self.wheel_free[wh.active])
                fg, f = (f, 0.0) if free else (0.0, f)
                if fg != wh.free.max_force:
                    wh.free.max_force = fg
                if free:
                    wh.free.groove_a, wh.free.groove_b = (x - c, y - s), (x + c, y + s)
            if f != wh.force:
                wh.force = f
                wh.joint.max_force = f
            if wh.active is None:
                if lib is not None:
                    h = wh.joint._constraint
                    lib.cpGrooveJointSetGrooveA(h, (x - c, y - s))
                    lib.cpGrooveJointSetGrooveB(h, (x + c, y + s))
                else:
                    wh.joint.groove_a = (x - c, y - s)
                    wh.joint.groove_b = (x + c, y + s)
            else:
                v = -r_w * self.wheel_cmd[wh.active]
                if lib is not None:
                    h = wh.ground._body
                    lib.cpBodySetPosition(h, (x, y))
                    lib.cpBodySetVelocity(h, (v * c, v * s))
                else:
                    wh.ground.position = (x, y)
                    wh.ground.velocity = (v * c, v * s)

    def _motors(self) -> None:
        for i, m in enumerate(self.motors):
            m.rate = -self.yaw_cmd[i]  # chipmunk: b.w - a.w = -rate

    def _accumulate_slip(self, dt: float) -> None:
        """Sample the grounded wheels' ground velocities (once per `step`) and integrate the slip."""
        r_w = self.build.r_w
        sl, sa = self.slip, self._sample
        for wh in self.wheels:
            if self.grip[wh.axis] < 0.5:
                continue
            body = self.links[wh.axis]
            v = body.velocity_at_local_point(wh.local)
            a = body.angle
            c, s = math.cos(a), math.sin(a)
            v_roll = v.x * c + v.y * s
            v_lat = -v.x * s + v.y * c
            sl["lateral_m"] += abs(v_lat) * dt
            sl["travel_m"] += math.hypot(v.x, v.y) * dt
            sl["lat_speed_max"] = max(sl["lat_speed_max"], abs(v_lat))
            sa["lateral_m"] += abs(v_lat) * dt
            sa["travel_m"] += math.hypot(v.x, v.y) * dt
            sa["lat_speed_max"] = max(sa["lat_speed_max"], abs(v_lat))
            if wh.active is not None:
                sl["rolling_m"] += abs(v_roll + r_w * float(self.wheel_cmd[wh.active])) * dt

    def _update_obstacles(self, h: float) -> None:
        for idx, o in enumerate(self.obstacle_specs):
            if o.track is not None:
                # a kinematic body moved at the velocity that puts it on the track at the end of the substep
                ob = self.obstacles[idx]
                if self.track_origin is None:
                    ob.velocity = (0.0, 0.0)
                    continue
                p = o.track.at(self.t + h - self.track_origin)[0] + self._track_offset(idx)
                ob.velocity = ((p[0] - ob.position.x) / h, (p[1] - ob.position.y) / h)
                continue
            if o.repeat_s and self.t - self._obst_pass_start[idx] >= o.repeat_s:
                # restart the pass relative to where the robot is now (soak: the obstacle passes repeatedly)
                self._obst_pass_start[idx] = self.t
                shift = self.w()[:2] - self.w0[:2]
                p = self._obst_origin[idx] + shift - np.asarray(o.vel) * o.t0
                ob = self.obstacles[idx]
                ob.position = (float(p[0]), float(p[1]))
                self.space.reindex_shapes_for_body(ob)

    def _track_offset(self, idx: int) -> np.ndarray:
        """A tracked obstacle's displacement by jump faults (its origin moved from the track's start)."""
        return self._obst_origin[idx] - self._obst_origin_track[idx]

    def step(self, dt: float) -> None:
        """Advance dt seconds in substeps of 1/substep_hz (at least one)."""
        k = max(1, int(round(dt * self.p.substep_hz)))
        h = dt / k
        self._motors()
        for _ in range(k):
            self._update_pitch(h)
            self._update_obstacles(h)
            self._reanchor()
            self.space.step(h)
            self.wheel_angle += h * self.wheel_cmd
            self.t += h
        self._accumulate_slip(dt)

    # ------------------------------------------------------------------ ground truth
    def segments(self) -> np.ndarray:
        """Centre-line segments of head and links, (n+1, 2, 2) from the true state."""
        w, phi = self.w(), self.phi()
        jp = joint_points(self.build, w, phi)
        starts = np.vstack((w[None, :2], jp[:-1]))
        return np.stack((starts, jp), axis=1)

    def clearance(self) -> float:
        """min over obstacles and links of (distance centre -> centre line) - obstacle radius [m]."""
        if not self.obstacles:
            return math.inf
        seg = self.segments()
        a, b = seg[:, 0], seg[:, 1]
        ab = b - a
        best = math.inf
        for o, spec in zip(self.obstacles, self.obstacle_specs):
            p = np.array([o.position.x, o.position.y])
            tt = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
            d = np.hypot(*(a + tt[:, None] * ab - p).T).min() - spec.radius - self.p.link_radius_m
            best = min(best, float(d))
        return best

    def truth(self) -> Truth:
        w, phi = self.w(), self.phi()
        lifted = self.grip < 0.5
        margin = float(stability_margin(self.build, w, phi, lifted))
        return Truth(self.t, w, phi, lifted, margin, self.clearance(), self.obstacle_positions())

    @staticmethod
    def _empty_sample() -> dict:
        return {"lateral_m": 0.0, "travel_m": 0.0, "lat_speed_max": 0.0, "transition": False}

    def take_slip_sample(self) -> dict:
        """The slip of the grounded wheels since the previous call (lateral_m, travel_m, lat_speed_max) and
        whether any axis was lifting or lowering in that time (`transition`); starts the next sample."""
        s, self._sample = self._sample, self._empty_sample()
        return s

    def slip_summary(self) -> dict:
        sl = self.slip
        travel = max(sl["travel_m"], 1e-12)
        return {
            "lateral_slip_ratio": sl["lateral_m"] / travel,
            "rolling_slip_ratio": sl["rolling_m"] / travel,
            "lateral_slip_speed_max": sl["lat_speed_max"],
            "wheel_travel_m": sl["travel_m"],
        }
