"""The HIL plant: a top-down 2-D pymunk model of the articulated mobile robot, with a 3-D static support.

Bodies (docs/design.md §Model geometry, 0-based indices):
  head   from p_h to joint_1 (length l), body frame origin at p_h, local +x along e(theta_h);
  link i from joint_i to joint_{i+1} (length 2 l), body frame origin at axis_i, local +x along e(theta_i).
The body angle of every pymunk body is its attitude theta (so theta_h = head.angle, phi_i = link_i.angle -
link_{i-1}.angle). Yaw joints are PivotJoints at joint_i, driven by a SimpleMotor (the yaw servo's output:
rate from its velocity loop; max_force = its torque limit, 0 while the joint is inside its play) and bounded
by a RotaryLimitJoint at the build's joint_angle.

The rooms: `hil.world.support` (geometry from the build's parameters, the contact loads and the support margin),
`hil.world.actuators` (velocity loops, encoders, pitch servos), `hil.world.plant_wheels` (the wheel constraints, their
friction mu N_c from the contact loads), `hil.world.plant_obstacles` (the obstacle bodies), `hil.world.plant_params`
(the figures and the presets `xm430` and `ideal`), `hil.world.kernels` (the support's and the actuators' arithmetic
compiled, bit-equal to their numpy code; AMRD_KERNEL=numpy keeps the numpy code).

Support: every substep in which a pitch moves, else once per `step` (at most every SAMPLE_MIN_S of plant time: a
caller stepping at 1 kHz gets the support of one at 200 Hz, the shipped 100 Hz builds one per step as before), the
chain's weight is put on its contacts
(`support = compliant`: the unilateral contact-spring equilibrium of `hil.world.support`; `lever`: the lever rule
along the chain, the `ideal` preset). When the centre of mass leaves the support polygon of the contacts that
carry load (margin < 0) the robot tips (`tipping`): a tip event {t, grounded (1-based axes), margin_m} is
recorded and the robot is fallen from then on — no wheel has traction, no servo moves it, its body stays
where it fell; its nodes see their servos stall (`tipped`, read by `hil.world.nodes`).

Obstacles are kinematic circle bodies; the links carry Segment shapes so that a colliding obstacle really
pushes the robot. Ground truth (`truth()`) is independent of the daemon. Deterministic: no randomness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import numpy as np

from amrd.build.config import Build

from hil.world import chipmunk as cm
from hil.world.actuators import Encoders, PitchServos, VelocityLoops
from hil.world.body_io import BodyIO, wheel_motors, yaw_motors
from hil.world.plant_obstacles import OBST_CAT, ROBOT_CAT, Obstacles, ObstacleSpec, pymunk
from hil.world.plant_params import PlantParams
from hil.world.plant_slip import SlipMeter
from hil.world.plant_wheels import WheelContacts
from hil.world import kernels
from hil.world.support import (G, centre_lines, chain_poses, clearance_of, contact_loads, lever_loads,
                               support_margin)

#: the least plant time between two of a step's once-per-call computations [s]: the support solve at its first substep (a
#: pitch that moves is solved at every substep regardless) and the wheels' slip sample (integrated over the time since
#: the last). The body bends slowly: the shipped 100 Hz builds do both every 10 ms, once per call; once per 1 ms call at
#: 1 kHz they cost the nodes' process about 0.5 ms a tick, more than the rest of the plant's substep.
SAMPLE_MIN_S = 0.005

__all__ = ["G", "GROUNDED", "LIFTED", "LIFTING", "LOWERING", "ObstacleSpec", "Plant", "PlantParams", "Truth"]

GROUNDED, LIFTING, LIFTED, LOWERING = "grounded", "lifting", "lifted", "lowering"


@dataclass
class Truth:
    """One ground-truth sample of the plant."""

    t: float
    w: np.ndarray  # (3,)
    phi: np.ndarray  # (n,)
    lifted: np.ndarray  # (n,) bool: axes not fully supporting (grip < 0.5)
    margin: float  # support margin [m] of the true state over the axes with grip >= 0.5 (`hil.world.support`)
    clearance: float  # min distance obstacle centre -> link centre line, minus obstacle radius [m]
    obstacles: np.ndarray  # (k, 2)


class Plant:
    """pymunk model of the robot and its obstacles. Commands: `set_yaw_rate`, `set_wheel_rate`, `set_lift`;
    `step(dt)` advances dt in substeps; readback: `encoders()`, `wheel_encoder()`, `pitch_state(i)`; ground
    truth: `truth()`; the support: `tip_events`, `margin_min`, `tipped`."""

    def __init__(self, build: Build, params: PlantParams | None = None, w0=(0.0, 0.0, math.pi), phi0=None,
                 obstacles: list[ObstacleSpec] | tuple = ()):
        self.build = b = build
        self.p = p = params or PlantParams()
        self.n = n = b.n
        self.t = 0.0
        self._dt = 1.0 / float(p.substep_hz)
        self._carry = 0.0  # time asked for but not yet stepped (< one substep) [s]
        self._support_t = -math.inf  # plant time of the last support solve of `step` [s]
        self._slip_dt = 0.0  # plant time stepped since the last slip sample [s]
        self.space = sp = pymunk.Space()
        sp.gravity = (0.0, 0.0)
        sp.iterations = int(p.iterations)
        sp.damping = 1.0
        self._sk, _, self._gk = kernels.get()  # support_kernel, geometry_kernel (None: the numpy code)
        self.w0 = np.asarray(w0, dtype=float).copy()
        phi0 = np.zeros(n) if phi0 is None else np.asarray(phi0, dtype=float)
        self._build_chain(self.w0, phi0)
        self.wheel_room = WheelContacts(b, sp, self.links)
        self.wheel_room.io = BodyIO.make(self._bodies, self.motors, self.wheel_room.wheels, b.r_w)  # None: cffi
        self.wheels, self.active_wheels = self.wheel_room.wheels, self.wheel_room.active
        self.obst = Obstacles(sp, obstacles, p.physical_obstacles, self._on_contact)
        self.contacts = 0  # physical contact begin events

        # actuators and pitch
        self.pitch_transition_s = float(b.pitch_transition_s if p.pitch_transition_s is None else p.pitch_transition_s)
        T = np.full(n, self.pitch_transition_s)  # per axis (a slow servo: pitch_transition_axis)
        for i, Ti in p.pitch_transition_axis.items():
            T[int(i)] = float(Ti)
        self.pitch = PitchServos(T, p.pitch)
        self.yaw_loop, self.wheel_loop = VelocityLoops(n, p.yaw), VelocityLoops(b.n_w, p.wheel)
        self.yaw_enc, self.wheel_enc = Encoders(p.yaw), Encoders(p.wheel)
        self.yaw_cmd = np.zeros(n)
        self.wheel_cmd = np.zeros(b.n_w)
        self.wheel_angle = np.zeros(b.n_w)  # motor-side angle, integral of the motor rate
        self.wheel_rate = np.zeros(b.n_w)  # motor rate
        self.wheel_engaged = np.ones(b.n_w, dtype=bool)
        self._motor_set = (None, None)  # (rates, torques) last given to the pymunk motors
        self.lift_req = np.zeros(n, dtype=bool)
        self._pitch_idle = False  # every pitch settled at its request at the last substep, no request changed since
        self.wheel_free = np.zeros(b.n_w, dtype=bool)  # a wheel whose servo is off rolls freely
        self._masses = np.concatenate(([b.head_mass], np.asarray(b.seg_mass, dtype=float)))
        self._mass_column = self._masses[:, None]  # the centre of mass's weights, as a column
        self._mass_total = max(self._masses.sum(), 1e-12)
        self._weight = float(self._masses.sum()) * G
        K = len(self.wheel_room.wheels)
        self._pts, self._com, self._rows = np.empty((K, 2)), np.empty(2), np.empty((K, 3))  # `_shape`'s

        # support and tipping
        self.tipped = False
        self.tip_events: list[dict] = []
        self.margin_min = math.inf
        self.axis_load = np.zeros(n)
        self._lever: dict = {}  # support set -> its lever-rule loads
        self._force_of, self._force = None, []  # the contact loads `_reanchor`'s friction limits are of, and those

        self.slip_meter = SlipMeter(b.r_w, self.links, self.wheels)
        self._poses = self.wheel_room.poses()
        self._support()
        self._reanchor()

    def _build_chain(self, w0: np.ndarray, phi0: np.ndarray) -> None:
        """The head and link bodies at (w0, phi0), with their yaw joints."""
        b, p, sp = self.build, self.p, self.space
        l = b.l
        _, ax, th = chain_poses(l, w0, phi0)
        robot_filter = pymunk.ShapeFilter(group=1, categories=ROBOT_CAT, mask=OBST_CAT)
        mh = max(b.head_mass, p.min_body_mass_kg)
        self.head = pymunk.Body(mh, mh * l * l / 12.0)  # head: origin p_h, CoG at l/2 along e(theta_h)
        self.head.center_of_gravity = (0.5 * l, 0.0)
        self.head.angle = float(w0[2])  # angle first: chipmunk rotates about the CoG
        self.head.position = (float(w0[0]), float(w0[1]))
        hs = pymunk.Segment(self.head, (0.0, 0.0), (l, 0.0), p.link_radius_m)
        hs.filter = robot_filter
        sp.add(self.head, hs)
        self.links: list[pymunk.Body] = []
        self.motors: list[pymunk.SimpleMotor] = []
        prev = self.head
        for i in range(self.n):
            m = max(float(b.seg_mass[i]), p.min_body_mass_kg)
            body = pymunk.Body(m, m * (2.0 * l) ** 2 / 12.0 + m * b.cog_offset ** 2)
            body.center_of_gravity = (-b.cog_offset, 0.0)
            body.angle = float(th[i])
            body.position = (float(ax[i, 0]), float(ax[i, 1]))
            seg = pymunk.Segment(body, (-l, 0.0), (l, 0.0), p.link_radius_m)
            seg.filter = robot_filter
            pj = pymunk.PivotJoint(prev, body, (l, 0.0), (-l, 0.0))
            pj.collide_bodies = False
            mot = pymunk.SimpleMotor(prev, body, 0.0)
            mot.max_force = float(p.yaw_torque_nm)
            lim = pymunk.RotaryLimitJoint(prev, body, -b.joint_angle_max, b.joint_angle_max)
            sp.add(body, seg, pj, mot, lim)
            self.links.append(body)
            self.motors.append(mot)
            prev = body
        self._bodies = [self.head] + self.links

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
        lifted = bool(lifted)
        if lifted is not self.lift_req.item(i):
            self._pitch_idle = False  # a new request: the pitch servos have work again
            self.lift_req[i] = lifted

    def stop(self) -> None:
        self.yaw_cmd[:] = 0.0
        self.wheel_cmd[:] = 0.0

    # ------------------------------------------------------------------ readback
    @property
    def grip(self) -> np.ndarray:
        """(n,) in [0, 1]: how far each axis is down (1 grounded, 0 lifted)."""
        return self.pitch.grip

    @property
    def obstacles(self) -> list:
        return self.obst.bodies

    @property
    def obstacle_specs(self) -> list:
        return self.obst.specs

    @property
    def track_origin(self) -> float | None:
        return self.obst.track_origin

    @track_origin.setter
    def track_origin(self, t: float | None) -> None:
        self.obst.track_origin = t

    def phi(self) -> np.ndarray:
        io = self.wheel_room.io  # compiled: the same differences
        return io.joint_differences()[0] if io is not None else np.diff(np.array(cm.angles(self._bodies)))

    def phi_dot(self) -> np.ndarray:
        io = self.wheel_room.io
        return io.joint_differences()[1] if io is not None else np.diff(np.array(cm.angular_velocities(self._bodies)))

    def w(self) -> np.ndarray:
        return np.array(cm.pose(self.head))

    def encoders(self, i: int):
        """(yaw, yaw_rate) of yaw joint i as its servo reports them (quantised, `yaw.latency_s` old)."""
        a, b = (self.head if i == 0 else self.links[i - 1]), self.links[i]
        return self.yaw_enc.read(b.angle - a.angle, b.angular_velocity - a.angular_velocity)

    def joint_encoders(self, which=None) -> dict[int, tuple[float, float]]:
        """{i: `encoders(i)`} of the yaw joints i in `which` (None: every one), read at once."""
        if which is None:  # every joint: phi_i and its rate as differences of the bodies' attitudes, read at once
            io = self.wheel_room.io
            pairs = io.joint_encoders(self.yaw_enc) if io is not None else None  # compiled
            return dict(enumerate(pairs if pairs is not None else self.yaw_enc.read_pairs(*cm.joint_differences(
                self._bodies))))
        ang, vel = cm.angles(self._bodies), cm.angular_velocities(self._bodies)
        read = self.yaw_enc.read
        return {i: read(ang[i + 1] - ang[i], vel[i + 1] - vel[i]) for i in which}

    def wheel_encoders(self) -> list[tuple[float, float]]:
        """`wheel_encoder(k)` of every wheel motor k, read at once."""
        return self.wheel_enc.read_pairs(self.wheel_angle.tolist(), self.wheel_rate.tolist())

    def pitch_states(self) -> list[str]:
        """`pitch_state(i)` of every axis."""
        return [(LIFTED if g <= 0.0 else LIFTING) if req else (GROUNDED if g >= 1.0 else LOWERING)
                for g, req in zip(self.grip.tolist(), self.lift_req.tolist())]

    def wheel_encoder(self, k: int):
        """(angle, rate) of wheel motor k as its encoder reports them (quantised, `wheel.latency_s` old)."""
        return self.wheel_enc.read(float(self.wheel_angle[k]), float(self.wheel_rate[k]))

    def pitch_state(self, i: int) -> str:
        return self.pitch_states()[i]

    def pitch_stalled(self) -> np.ndarray:
        """(n,) bool: axes whose pitch servo has stalled against its load for `pitch.stall_fault_s`."""
        return self.pitch.stall_faults()

    def obstacle_positions(self) -> np.ndarray:
        return self.obst.positions()

    def obstacle_velocities(self) -> np.ndarray:
        return self.obst.velocities()

    def obstacle_radii(self) -> np.ndarray:
        return np.array([o.radius for o in self.obst.specs])

    def jump_obstacle(self, idx: int, dp) -> None:  # a fault: the tracker's obstacle jumps
        self.obst.jump(idx, dp)

    # ------------------------------------------------------------------ support
    def _on_contact(self, arbiter, space, data):
        self.contacts += 1

    def mass_points(self) -> np.ndarray:
        """(n+1, 2): the head's mass at p_h + l/2 e(theta_h), segment i's at axis_i - cog_offset e(theta_i)."""
        hx, hy = self.head.position
        a = self.head.angle
        pts = [(hx + 0.5 * self.build.l * math.cos(a), hy + 0.5 * self.build.l * math.sin(a))]
        co = self.build.cog_offset
        pts += [(x - co * c, y - co * s) for x, y, c, s in self._poses]
        return np.array(pts)

    def centre_of_mass(self) -> np.ndarray:
        return (self.mass_points() * self._mass_column).sum(0) / self._mass_total

    def contact_points(self) -> np.ndarray:
        """World points (K, 2) of every wheel contact (`wheels` order)."""
        return self.wheel_room.points(self._poses)

    def _shape(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(contact points (K, 2), centre of mass (2,), the equilibrium's rows (K, 3)) of the current shape, the
        values of `contact_points` and `centre_of_mass` (compiled: `hil.world.support_kernel.shape_into`); the
        arrays are the plant's own, overwritten by the next call."""
        if self._sk is None:  # the numpy path
            pts, com = self.contact_points(), self.centre_of_mass()
            return pts, com, np.column_stack((np.ones(len(pts)), pts - com))
        hx, hy, a = cm.pose(self.head)
        b = self.build
        self._sk.shape_into(np.array(self._poses), hx, hy, math.cos(a), math.sin(a), self.wheel_room.axis,
                            self.wheel_room.lateral, b.l, b.cog_offset, self._masses, self._mass_total,
                            self._pts, self._com, self._rows)
        return self._pts, self._com, self._rows

    def _margin(self, pts: np.ndarray, use: np.ndarray, com: np.ndarray) -> float:
        """`support_margin(pts[use], com)`: compiled while G is inside the hull, the reference's otherwise."""
        m = math.nan if self._sk is None else self._sk.margin_inside(pts, use, com.item(0), com.item(1))
        return support_margin(pts[use], com) if math.isnan(m) else m

    def _support(self) -> None:
        """Loads on the contacts from the current shape and pitch; a fall when the support is lost."""
        axis = self.wheel_room.axis
        k = self.grip[axis]
        pts, com, rows = self._shape()  # the shape of this substep, for loads and margin
        if self.p.support == "lever":
            key = tuple(bool(x) for x in self.grip > 0.0)
            if key not in self._lever:
                self._lever[key] = lever_loads(self.build.l, self.n, self.build.head_mass, self.build.seg_mass,
                                               self.build.cog_offset, self.grip > 0.0)
            per_axis = self._lever[key]
            counts = np.bincount(axis, minlength=self.n)
            self.contact_load = per_axis[axis] / np.maximum(counts[axis], 1) * k
        elif self._sk is None:
            self.contact_load = contact_loads(pts, k, com, self._weight)
        else:
            self.contact_load = self._sk.contact_loads_rows(rows, k, self._weight)  # equal to contact_loads
        self.axis_load = np.bincount(axis, weights=self.contact_load, minlength=self.n)
        if self.tipped:
            return
        margin = self._margin(pts, k > 0.0, com)
        self.margin_min = min(self.margin_min, margin)
        if margin < 0.0 and self.p.tipping:
            self.tipped = True
            grounded = [int(i) + 1 for i in np.flatnonzero(self.grip > 0.0)]
            self.tip_events.append({"t": float(self.t), "grounded": grounded, "margin_m": float(margin)})

    def support_summary(self) -> dict:
        """The plant-side figures of a run: its tip events and the least support margin it met [m]."""
        return {"tipped": bool(self.tip_events), "tip_events": [dict(e) for e in self.tip_events],
                "stability_margin_plant_min_m": float(self.margin_min)}

    def support_margin(self, min_grip: float = 0.5) -> float:
        """Signed distance [m] of the centre of mass inside the hull of the contacts of axes with grip >= min_grip."""
        k = self.grip[self.wheel_room.axis]
        pts, com, _ = self._shape()
        return self._margin(pts, k >= min_grip, com)

    # ------------------------------------------------------------------ physics
    def _reanchor(self) -> None:
        """Move every wheel constraint to its wheel: friction mu N_c; none once the robot has fallen."""
        if self._force_of is not self.contact_load or self.tipped:  # mu N_c, as Python floats, once per support solve
            self._force_of = self.contact_load
            self._force = [0.0] * len(self.wheels) if self.tipped else (self.p.mu * self.contact_load).tolist()
        force = self._force
        self.wheel_room.reanchor(self._poses, force, self.wheel_rate, self.wheel_free | ~self.wheel_engaged)

    def _actuate(self, h: float) -> None:
        """The velocity loops over one substep; the yaw servos' outputs on the pymunk motors."""
        full = 0.0 if self.tipped else float(self.p.yaw_torque_nm)
        io = self.wheel_room.io
        if io is not None and io.serves(self.yaw_loop, self._motor_set[1]):  # compiled: the motors set in the call
            self._motor_set = io.yaw_servo(self.yaw_loop, self.yaw_cmd, h, *self._motor_set, full)
        else:  # (rates, torques) last given to the motors
            self._motor_set = yaw_motors(self.yaw_loop, self.yaw_cmd, h, self.phi, self.motors, *self._motor_set,
                                         float(self.p.yaw_torque_nm), full)
        step = (io.wheel_step if io is not None and io.drives(self.wheel_loop)
                else partial(wheel_motors, room=self.wheel_room))  # the wheels' motors (compiled, or numpy + cffi)
        self.wheel_rate, self.wheel_engaged, self.wheel_angle = step(self.wheel_loop, cmd=self.wheel_cmd, h=h,
                                                                     free=self.wheel_free, engaged=self.wheel_engaged,
                                                                     angle=self.wheel_angle)

    def _accumulate_slip(self, dt: float) -> None:
        """The slip over the `dt` since the last sample (none once the robot has fallen)."""
        if not self.tipped:
            self.slip_meter.accumulate(dt, self.grip.tolist(), self.wheel_rate.tolist())

    def _shift(self) -> np.ndarray:
        """The robot's displacement from its start [m] (2,)."""
        return self.w()[:2] - self.w0[:2]

    def _freeze(self) -> None:
        """A fallen robot lies where it fell."""
        for body in [self.head] + self.links:
            body.velocity = (0.0, 0.0)
            body.angular_velocity = 0.0

    def step(self, dt: float) -> None:
        """Advance dt seconds in fixed substeps of h = 1/substep_hz. A remainder shorter than h is carried to
        the next call: the plant's time `t` stays within one substep of its caller's, and a burst of calls a
        few microseconds apart (a real-time caller working off a backlog) costs no substeps at all. The
        contact loads and the support margin are recomputed at the first substep of a call (once SAMPLE_MIN_S of
        plant time has passed since the last solve) and at every substep in which a pitch moves (a grip fading
        under its axis' load; the body bends slowly); the slip is sampled at the end of a call once SAMPLE_MIN_S
        of plant time has passed since the last sample, over that time."""
        self._carry += dt
        k = int(self._carry * self.p.substep_hz + 1e-6)
        if k <= 0:
            return
        h = self._dt
        self._carry = max(0.0, self._carry - k * h)
        for j in range(k):
            moving = False if self._pitch_idle else self.pitch.step(self.lift_req, self.axis_load, h)
            self._pitch_idle = not moving
            if moving:
                self.slip_meter.sample["transition"] = True
            self.obst.update(self.t, h, self._shift)
            self._actuate(h)
            self._poses = self.wheel_room.poses()
            if moving or (j == 0 and self.t - self._support_t >= SAMPLE_MIN_S - 0.5 * h):
                self._support()
                self._support_t = self.t
            self._reanchor()
            if self.tipped:
                self._freeze()
            self.space.step(h)
            self.t += h
        if self.tipped:
            self._freeze()
        self._slip_dt += k * h
        if self._slip_dt >= SAMPLE_MIN_S - 0.5 * h:
            self._accumulate_slip(self._slip_dt)
            self._slip_dt = 0.0

    # ------------------------------------------------------------------ ground truth
    def segments(self) -> np.ndarray:
        """Centre-line segments of head and links, (n+1, 2, 2) from the true state."""
        return centre_lines(self.build.l, self.w(), self.phi())

    def clearance(self) -> float:
        """min over obstacles and links of (distance centre -> centre line) - obstacle radius [m]."""
        if not self.obst.bodies:
            return math.inf
        if self._gk is not None:  # compiled, the same arithmetic (the attitudes' cosines and sines numpy's)
            x0, y0, a0 = cm.pose(self.head)
            th = a0 + np.cumsum(self.phi())
            return self._gk.clearance(x0, y0, math.cos(a0), math.sin(a0), np.cos(th), np.sin(th), self.build.l,
                                      self.obst.positions(), np.array([o.radius for o in self.obst.specs], dtype=float),
                                      float(self.p.link_radius_m))
        return self.clearance_numpy()

    def clearance_numpy(self) -> float:
        """`clearance` in numpy over `segments` (the compiled one's reference)."""
        if not self.obst.bodies:
            return math.inf
        return clearance_of(self.segments(), self.obst.positions(), [o.radius for o in self.obst.specs],
                            self.p.link_radius_m)

    def truth(self) -> Truth:
        lifted = self.grip < 0.5
        return Truth(self.t, self.w(), self.phi(), lifted, self.support_margin(0.5), self.clearance(),
                     self.obstacle_positions())

    @property
    def slip(self) -> dict:
        """The slip accumulated over the whole run (lateral_m, rolling_m, travel_m, lat_speed_max)."""
        return self.slip_meter.slip

    def take_slip_sample(self) -> dict:
        """The slip of the grounded wheels since the previous call (lateral_m, travel_m, lat_speed_max) and
        whether any axis was lifting or lowering in that time (`transition`); starts the next sample."""
        return self.slip_meter.take_sample()

    def slip_summary(self) -> dict:
        return self.slip_meter.summary()
