"""Telemetry and events -> Foxglove messages (the well-known `foxglove.*` schemas), as pure functions.

One telemetry document of `amr/R/state` (docs/zenoh-api.md) and the robot's Build give, on these topics:

  /amr/scene       foxglove.SceneUpdate      the robot body in the world frame (entities below)
  /amr/transforms  foxglove.FrameTransforms  world -> head (w) and world -> head_desired (w_d)
  /amr/signals     JSON (schema amrd.Signals) the plot-able figures: phi, phi_dot, rho_dot per axis,
                                             u, u_scale, s, V, kappa, margin, d_min, head error, timing
  /amr/telemetry   JSON (schema amrd.Telemetry) the telemetry document as received
and an event of `amr/R/event` gives a foxglove.Log on /amr/log.

Scene entities (frame "world", z up, the floor at z = 0), all replaced by every update:
  body      one cube per link (2 l long, centred on its wheel axis, along theta_i) and the spine
            through the head point, the joints and the tail
  axes      every wheel axis as a line between its two wheels, and the wheels as cylinders, coloured
            by the axis's pitch state (grounded green, lifted orange, lifting/grounding yellow,
            unknown grey); a lifted axis is drawn LIFT_DRAW_M above the floor; active wheels darker
  head      the head link (p_h to joint 1), an arrow in the direction of travel e(theta_h + pi)
            and a label "STATE  mode"
  desired   w_d as a translucent arrow, the desired head path ahead (the daemon's 'plan' event: the
            trajectory sampled from now on; without one, a trail of past w_d) and the head's own path so far
  obstacles a marker per obstacle (the controller treats them as points: the radius is only
            drawn), an arrow of its estimated velocity scaled to ARROW_HORIZON_S of motion, and
            a dot where the mode selection predicts it one switching period dT ahead
  d_min     a line from the closest wheel axis to the closest obstacle, labelled with d_min

Time: every message is stamped (header timestamp and log time) with the daemon's own UNIX time
`t_wall` (UTC; events carry the same clock), not the receiver's, so a live view, a recording, the
journal and the CAN trace of the same run line up. A lock-step run's wall clock is virtual: its file
is anchored at the UNIX time it was written (`Timebase.anchor`). A document without t_wall is placed
at its `t` (seconds since the daemon opened), with an offset across daemon restarts (`Timebase`).
Log times never go back in the order written.

Everything here is a function of (view state, document) returning (messages, next view state).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace

import numpy as np

from foxglove import messages as fm

from amrd.jsonsafe import json_safe

from amrd.ctl.telemetry import head_error, normalize
from amrd.model.kinematics import axis_points, e_perp, joint_points, thetas

TOPIC_SCENE = "/amr/scene"
TOPIC_TF = "/amr/transforms"
TOPIC_SIGNALS = "/amr/signals"
TOPIC_TELEMETRY = "/amr/telemetry"
TOPIC_LOG = "/amr/log"
TOPICS = (TOPIC_SCENE, TOPIC_TF, TOPIC_SIGNALS, TOPIC_TELEMETRY, TOPIC_LOG)

WORLD, HEAD, HEAD_DESIRED = "world", "head", "head_desired"
LIFT_DRAW_M = 0.02  # how far above the floor a lifted axis is drawn [m]
LINK_HEIGHT_M = 0.03
OBSTACLE_DRAW_R_M = 0.02  # marker radius of a point obstacle [m]
ARROW_HORIZON_S = 5.0  # an obstacle's velocity arrow shows this much motion
TRAIL_STEP_M = 0.002  # a path point is added once the head (or w_d) moved this far
TRAIL_MAX = 2000  # path points kept per path (oldest dropped)
RESTART_JUMP_S = 1.0  # time going back by more than this is a daemon restart
RESTART_GAP_S = 1.0  # a restarted daemon's time is drawn this long after the old one's last sample

_GROUNDED = (0.20, 0.70, 0.30, 1.0)
_LIFTED = (1.00, 0.50, 0.00, 1.0)
_MOVING = (1.00, 0.85, 0.10, 1.0)
_UNKNOWN = (0.55, 0.55, 0.55, 1.0)
_LINK = (0.60, 0.64, 0.70, 0.9)
_SPINE = (0.25, 0.25, 0.30, 1.0)
_HEAD = (0.15, 0.40, 0.90, 1.0)
_DESIRED = (0.85, 0.20, 0.80, 0.6)
_OBSTACLE = (0.85, 0.15, 0.15, 0.9)
_PREDICTED = (0.95, 0.55, 0.55, 0.8)
_DMIN = (0.95, 0.75, 0.10, 1.0)
_PITCH_COLOURS = {"grounded": _GROUNDED, "lifted": _LIFTED, "lifting": _MOVING, "grounding": _MOVING}

# event kind -> foxglove.Log level (a state event into ESTOP/FAULT is an error, see `_log_level`)
_ERROR_KINDS = {"internal_error", "can_bus_off", "selection_error"}
_WARNING_KINDS = {"guard", "selection_late", "selection_fallback", "bad_input", "pose_rejected", "realtime",
                  "can_error_frame", "can_nodes", "can_tx_error", "can_bad_frame", "can_foreign_frame", "can_restarted",
                  "selection_worker"}
_DEBUG_KINDS = {"mode_switch", "plan"}

_NUM = {"type": ["number", "null"]}
_VEC = {"type": "array", "items": _NUM}
SIGNALS_SCHEMA = {
    "title": "amrd.Signals",
    "description": "Plot-able figures of one amrd telemetry document (null: not available)",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "telemetry time [s] (plus the restart offset)"},
        "seq": {"type": ["integer", "null"]},
        "state": {"type": ["string", "null"]},
        "mode": {"type": ["integer", "null"], "description": "mode index sigma"},
        "mode_label": {"type": ["string", "null"]},
        "lifted": {"type": "array", "items": {"type": "boolean"}},
        "lifted_count": {"type": ["integer", "null"]},
        "phi": {**_VEC, "description": "joint angles phi_i [rad]"},
        "phi_dot": {**_VEC, "description": "measured joint rates [rad/s]"},
        "rho_dot": {**_VEC, "description": "measured wheel rates [rad/s]"},
        "u_phi_dot": {**_VEC, "description": "commanded joint rates (u, eqs 17-22, after limits) [rad/s]"},
        "u_rho_dot": {**_VEC, "description": "commanded wheel rates [rad/s]"},
        "u_scale": {**_NUM, "description": "rate-limit scale of u (1 = none)"},
        "s": {**_NUM, "description": "singularity measure"},
        "V": {**_NUM, "description": "sub-task cost V = sum 1/d (eq 29)"},
        "kappa": {**_NUM, "description": "kappa(t) (eq 22)"},
        "margin": {**_NUM, "description": "static-stability margin [m]"},
        "d_min": {**_NUM, "description": "closest axis-obstacle distance [m]"},
        "head_error": {**_NUM, "description": "|w[:2] - w_d[:2]| [m]"},
        "pose_age_s": _NUM,
        "timing": {"type": "object", "description": "the daemon's loop timing (ticks, overruns, skipped, "
                                                    "lateness_us, tick_us and feedback_age_us {p50, p99, "
                                                    "max}, selection_ms)"},
    },
}
TELEMETRY_SCHEMA = {"title": "amrd.Telemetry", "description": "amr/R/state as received (docs/zenoh-api.md)",
                    "type": "object"}


@dataclass(frozen=True)
class Timebase:
    """A document's time -> the view's time (UNIX seconds, UTC): never going back within one view or file.

    A document carrying `t_wall` (the daemon's UNIX time) is placed at t_wall + `offset`, where `offset`
    is 0, or, with `anchor` (a lock-step run, whose wall clock is virtual), what puts the first document
    at the UNIX time `anchor`. A document with only `t` (seconds since the daemon opened) is placed at
    t + `offset`; `offset` then grows at every daemon restart, seen as its `seq` going back or (without
    seq) its t going back by more than RESTART_JUMP_S, so that the new daemon's time is placed
    RESTART_GAP_S after the last sample of the old one. Telemetry and events share `last`: nothing is
    placed before what was placed last (an event stamped later in a tick than its telemetry moves the
    next telemetry up by that much), so the log times of a file are monotonic in the order written.
    """

    offset: float = 0.0  # added to a document's time [s]
    last: float | None = None  # the latest time placed on the view [s]
    last_seq: int | None = None
    anchor: float | None = None  # UNIX time of the first document when the stream's clock is virtual

    def _place(self, x: float, seq: int | None, restart: bool) -> "Timebase":
        if self.last is None:
            off = self.anchor - x if self.anchor is not None else self.offset
            return Timebase(off, x + off, seq, self.anchor)
        if restart:
            off = self.last - x + RESTART_GAP_S
            return Timebase(off, x + off, seq, self.anchor)
        return Timebase(self.offset, max(x + self.offset, self.last), seq if seq is not None else self.last_seq,
                        self.anchor)

    def telemetry(self, t: float | None, seq: int | None = None,
                  t_wall: float | None = None) -> tuple["Timebase", float]:
        """-> (next timebase, the document's time in seconds on the view's clock)."""
        wall = t_wall is not None and math.isfinite(t_wall)
        x = t_wall if wall else t
        if x is None or not math.isfinite(x):
            return self, self.now()
        restart = not wall and self.last is not None and (
            (seq is not None and self.last_seq is not None and seq < self.last_seq)
            or x + self.offset < self.last - RESTART_JUMP_S)
        nxt = self._place(x, seq, restart)
        return nxt, nxt.last

    def event(self, t: float | None, t_wall: float | None = None) -> tuple["Timebase", float]:
        """-> (next timebase, the event's time on the view's clock): its own time, never before `last`."""
        x = t_wall if t_wall is not None and math.isfinite(t_wall) else t
        if x is None or not math.isfinite(x):
            return self, self.now()
        nxt = self._place(x, self.last_seq, False)
        return nxt, nxt.last

    def now(self) -> float:
        return self.last if self.last is not None else 0.0


@dataclass(frozen=True)
class View:
    """What a view remembers between documents: its timebase and the two paths (tuples of (x, y))."""

    timebase: Timebase = field(default_factory=Timebase)
    head_path: tuple = ()
    desired_path: tuple = ()
    plan: tuple = ()  # the desired head path ahead from the daemon's 'plan' event: ((t_ctrl, x, y), ...)
    t_ctrl: float | None = None  # the latest telemetry's controller time (the plan is drawn from there on)
    last_scene: float | None = None  # the view time of the latest SceneUpdate (the scene rate)


@dataclass(frozen=True)
class Out:
    topic: str
    message: object  # a foxglove message, or a dict for the JSON topics
    log_time: int  # ns


def ns(t: float) -> int:
    return int(round(t * 1e9))


def _ts(t: float):
    sec = math.floor(t)
    return fm.Timestamp(int(sec), int(round((t - sec) * 1e9)) % 1_000_000_000)


def _color(c) -> fm.Color:
    return fm.Color(r=c[0], g=c[1], b=c[2], a=c[3])


def _p3(x, y, z=0.0) -> fm.Point3:
    return fm.Point3(x=float(x), y=float(y), z=float(z))


def _quat_yaw(a: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(a / 2.0), w=math.cos(a / 2.0))


def _pose(x, y, z=0.0, yaw=0.0, q=None) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)), orientation=q or _quat_yaw(yaw))


def _quat_yaw_roll90(a: float) -> fm.Quaternion:
    """yaw a after a +90 deg roll: a cylinder's axis (local z) along e_perp(a), a wheel's axle."""
    c, s = math.cos(a / 2.0), math.sin(a / 2.0)
    r = math.sqrt(0.5)
    return fm.Quaternion(x=c * r, y=s * r, z=s * r, w=c * r)


def _finite(v) -> bool:
    return v is not None and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)


def _num(x):
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else None


def _nums(v):
    return [_num(x) for x in v] if isinstance(v, list) else []


def _points2(v) -> list:
    """[[x, y], ...] or [{"p": [x, y]}, ...] -> finite (x, y) pairs (others dropped, positions kept)."""
    out = []
    for o in v if isinstance(v, list) else []:
        p = o.get("p") if isinstance(o, dict) else o
        out.append((float(p[0]), float(p[1])) if isinstance(p, list) and len(p) == 2 and _finite(p) else None)
    return out


def _trail(path: tuple, p) -> tuple:
    if p is None:
        return path
    if path and math.hypot(p[0] - path[-1][0], p[1] - path[-1][1]) < TRAIL_STEP_M:
        return path
    return (path + ((float(p[0]), float(p[1])),))[-TRAIL_MAX:]


def _pitch_states(doc: dict, lifted, n: int) -> list[str]:
    """Measured pitch state per axis where the feedback knows it, else the commanded one."""
    pitch = doc.get("pitch")
    out = []
    for i in range(n):
        p = pitch[i] if isinstance(pitch, list) and len(pitch) == n and isinstance(pitch[i], str) else "unknown"
        if p not in _PITCH_COLOURS:
            p = ("lifted" if lifted[i] else "grounded") if lifted is not None else "unknown"
        out.append(p)
    return out


# ---------------------------------------------------------------------------------------------- the scene
def _body_entities(build, w, phi, states, t) -> list:

    w_a, phi_a = np.asarray(w, dtype=float), np.asarray(phi, dtype=float)
    ax = axis_points(build, w_a, phi_a)
    jt = joint_points(build, w_a, phi_a)
    th = thetas(w_a, phi_a)
    l, r_w, tread = build.l, build.r_w, build.tread
    ts = _ts(t)
    cubes = [fm.CubePrimitive(pose=_pose(ax[i, 0], ax[i, 1], r_w, th[i]),
                              size=fm.Vector3(x=2.0 * l * 0.92, y=0.5 * tread, z=LINK_HEIGHT_M), color=_color(_LINK))
             for i in range(build.n)]
    spine = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.006, color=_color(_SPINE),
                             points=[_p3(w_a[0], w_a[1], r_w)] + [_p3(x, y, r_w) for x, y in jt])
    body = fm.SceneEntity(timestamp=ts, frame_id=WORLD, id="body", cubes=cubes, lines=[spine])

    ep = e_perp(th)
    active = {int(j) for j in build.wheel_axis}
    line_pts, line_cols, wheels = [], [], []
    wheel_w = max(0.25 * r_w, 0.005)
    for i in range(build.n):
        col = _PITCH_COLOURS.get(states[i], _UNKNOWN)
        z = r_w + (LIFT_DRAW_M if states[i] in ("lifted", "lifting") else 0.0)
        for side in (1.0, -1.0):
            c = ax[i] + side * 0.5 * tread * ep[i]
            line_pts.append(_p3(c[0], c[1], z))
            line_cols.append(_color(col))
            shade = 0.6 if i in active else 1.0
            wheels.append(fm.CylinderPrimitive(
                pose=_pose(c[0], c[1], z, q=_quat_yaw_roll90(float(th[i]))),
                size=fm.Vector3(x=2.0 * r_w, y=2.0 * r_w, z=wheel_w),
                bottom_scale=1.0, top_scale=1.0, color=_color((col[0] * shade, col[1] * shade, col[2] * shade, 1.0))))
    axes = fm.SceneEntity(timestamp=ts, frame_id=WORLD, id="axes", cylinders=wheels, lines=[fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineList, thickness=0.008, points=line_pts, colors=line_cols,
        color=_color(_GROUNDED))])
    return [body, axes]


def _head_entity(build, w, label, t):
    x, y, th = w
    l, z, width = (build.l, build.r_w, 0.6 * build.tread) if build is not None else (0.05, 0.03, 0.06)
    fwd = th + math.pi
    mid = (x + 0.5 * l * math.cos(th), y + 0.5 * l * math.sin(th))  # the head link runs p_h -> joint 1
    return fm.SceneEntity(
        timestamp=_ts(t), frame_id=WORLD, id="head",
        cubes=[fm.CubePrimitive(pose=_pose(mid[0], mid[1], z, th), size=fm.Vector3(x=l, y=width, z=0.04),
                                color=_color(_HEAD))],
        arrows=[fm.ArrowPrimitive(pose=_pose(x, y, z, fwd), shaft_length=1.2 * l, shaft_diameter=0.006,
                                  head_length=0.3 * l, head_diameter=0.016, color=_color(_HEAD))],
        texts=[fm.TextPrimitive(pose=_pose(x, y, z + 0.08), billboard=True, font_size=14.0, scale_invariant=True,
                                color=fm.Color(r=1.0, g=1.0, b=1.0, a=1.0), text=label)])


def plan_ahead(view: View) -> tuple:
    """The points of the plan at or after the current controller time ((x, y), ...); () without a plan."""
    if not view.plan:
        return ()
    tc = view.t_ctrl if view.t_ctrl is not None else -math.inf
    return tuple((x, y) for t, x, y in view.plan if t >= tc)


def _desired_entity(build, w_d, view: View, t):
    l = build.l if build is not None else 0.05
    arrows = []
    if w_d is not None:
        arrows.append(fm.ArrowPrimitive(pose=_pose(w_d[0], w_d[1], 0.005, w_d[2] + math.pi), shaft_length=1.2 * l,
                                        shaft_diameter=0.006, head_length=0.3 * l, head_diameter=0.016,
                                        color=_color(_DESIRED)))
    lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.004, color=_color(c),
                              points=[_p3(x, y, 0.002) for x, y in path])
             for path, c in ((plan_ahead(view) if view.plan else view.desired_path, _DESIRED), (view.head_path, _HEAD))
             if len(path) >= 2]
    return fm.SceneEntity(timestamp=_ts(t), frame_id=WORLD, id="desired", arrows=arrows, lines=lines)


def _obstacle_entity(obstacles, velocities, dT, t):
    cyl, arrows, dots = [], [], []
    for k, p in enumerate(obstacles):
        if p is None:
            continue
        cyl.append(fm.CylinderPrimitive(pose=_pose(p[0], p[1], 0.05), size=fm.Vector3(
            x=2 * OBSTACLE_DRAW_R_M, y=2 * OBSTACLE_DRAW_R_M, z=0.1), bottom_scale=1.0, top_scale=1.0,
            color=_color(_OBSTACLE)))
        v = velocities[k] if k < len(velocities) else None
        if v is None:
            continue
        speed = math.hypot(v[0], v[1])
        if speed > 1e-6:
            length = speed * ARROW_HORIZON_S
            arrows.append(fm.ArrowPrimitive(pose=_pose(p[0], p[1], 0.1, math.atan2(v[1], v[0])),
                                            shaft_length=0.75 * length, shaft_diameter=0.005,
                                            head_length=0.25 * length, head_diameter=0.014, color=_color(_OBSTACLE)))
        dots.append(fm.SpherePrimitive(pose=_pose(p[0] + v[0] * dT, p[1] + v[1] * dT, 0.1),
                                       size=fm.Vector3(x=0.015, y=0.015, z=0.015), color=_color(_PREDICTED)))
    return fm.SceneEntity(timestamp=_ts(t), frame_id=WORLD, id="obstacles", cylinders=cyl, arrows=arrows,
                          spheres=dots)


def _dmin_entity(build, w, phi, obstacles, d_min, t):
    from amrd.model.kinematics import axis_points

    obs = np.array([p for p in obstacles if p is not None], dtype=float).reshape(-1, 2)
    if not obs.shape[0]:
        return None
    ax = axis_points(build, np.asarray(w, dtype=float), np.asarray(phi, dtype=float))
    d = np.hypot(*(ax[:, None, :] - obs[None, :, :]).transpose(2, 0, 1))
    i, k = np.unravel_index(int(np.argmin(d)), d.shape)
    a, o = ax[i], obs[k]
    value = d_min if d_min is not None else float(d[i, k])
    z = build.r_w + 0.05
    return fm.SceneEntity(
        timestamp=_ts(t), frame_id=WORLD, id="d_min",
        lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.004, color=_color(_DMIN),
                                points=[_p3(a[0], a[1], z), _p3(o[0], o[1], z)])],
        texts=[fm.TextPrimitive(pose=_pose(0.5 * (a[0] + o[0]), 0.5 * (a[1] + o[1]), z + 0.02), billboard=True,
                                font_size=12.0, scale_invariant=True, color=_color(_DMIN),
                                text=f"d_min {value:.3f} m (axis {i + 1})")])


def scene_update(build, doc: dict, s: dict, view: View, t: float) -> fm.SceneUpdate:
    """The SceneUpdate of one normalized document `s` (see module docstring); build may be None."""
    n = build.n if build is not None else None
    w, phi = s["w"], s["phi"]
    drawable = build is not None and _finite(w) and phi is not None and len(phi) == n and _finite(phi)
    entities = []
    if drawable:
        entities += _body_entities(build, w, phi, _pitch_states(doc, s["lifted"], n), t)
    if _finite(w):
        label = f"{s['state'] or '?'}  {s['mode_label'] or ('mode ' + str(s['mode']) if s['mode'] is not None else '')}"
        entities.append(_head_entity(build, w, label.strip(), t))
    entities.append(_desired_entity(build, s["w_d"] if _finite(s["w_d"]) else None, view, t))
    obstacles = _points2(doc.get("obstacles"))
    entities.append(_obstacle_entity(obstacles, _points2(doc.get("obstacle_vel")),
                                     build.dT if build is not None else 1.0, t))
    if drawable:
        e = _dmin_entity(build, w, phi, obstacles, s["d_min"], t)
        if e is not None:
            entities.append(e)
    # deletions are applied before the entities: nothing stale survives (e.g. an obstacle that left)
    return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(timestamp=_ts(t), type=fm.SceneEntityDeletionType.All)],
                          entities=entities)


def transforms(s: dict, t: float) -> fm.FrameTransforms | None:
    """world -> head (x_h, y_h, yaw theta_h: the head frame's x axis points along the body, e(theta_h)),
    world -> head_desired (w_d)."""
    out = []
    for child, w in ((HEAD, s["w"]), (HEAD_DESIRED, s["w_d"])):
        if _finite(w):
            out.append(fm.FrameTransform(timestamp=_ts(t), parent_frame_id=WORLD, child_frame_id=child,
                                         translation=fm.Vector3(x=w[0], y=w[1], z=0.0), rotation=_quat_yaw(w[2])))
    return fm.FrameTransforms(transforms=out) if out else None


def signals(doc: dict, s: dict, t: float) -> dict:
    """The plot-able figures (SIGNALS_SCHEMA); NaN and missing values are null."""
    timing = dict(s["tick"]) if isinstance(s["tick"], dict) else {}
    sel = doc.get("selection")
    if isinstance(sel, dict):
        timing["selection_ms"] = _num(sel.get("last_ms"))
    lifted = s["lifted"] or []
    seq = doc.get("seq")
    return {
        "t": t, "seq": seq if isinstance(seq, int) and not isinstance(seq, bool) else None,
        "state": s["state"], "mode": s["mode"], "mode_label": s["mode_label"],
        "lifted": list(lifted), "lifted_count": int(sum(lifted)) if s["lifted"] is not None else None,
        "phi": _nums(s["phi"]), "phi_dot": _nums(s["phi_dot"]), "rho_dot": _nums(s["rho_dot"]),
        "u_phi_dot": _nums(s["u_phi_dot"]), "u_rho_dot": _nums(s["u_rho_dot"]),
        "u_scale": _num(doc.get("u_scale")), "s": _num(s["s"]), "V": _num(s["V"]), "kappa": _num(doc.get("kappa")),
        "margin": _num(doc.get("margin")), "d_min": _num(s["d_min"]), "head_error": head_error(s["w"], s["w_d"]),
        "pose_age_s": _num(s["pose_age_s"]), "timing": json_safe(timing),
    }


def telemetry_messages(view: View, doc: dict, build, scene_hz: float | None = None) -> tuple[list[Out], View]:
    """One telemetry document -> (messages on /amr/scene, /amr/transforms, /amr/signals, /amr/telemetry,
    next view). `build` (amrd.build.config.Build or None) gives the geometry; without it there is no body.
    `scene_hz`: at most this many SceneUpdates a second of view time (None: one per document); the other
    topics carry every document."""
    s = normalize(doc)
    seq = doc.get("seq")
    tb, t = view.timebase.telemetry(s["t"], seq if isinstance(seq, int) and not isinstance(seq, bool) else None,
                                    _num(doc.get("t_wall")))
    w, w_d = s["w"], s["w_d"]
    tc = _num(doc.get("t_ctrl"))
    view = replace(view, timebase=tb, t_ctrl=tc, plan=view.plan if tc is not None else (),
                   head_path=_trail(view.head_path, w[:2] if _finite(w) else None),
                   desired_path=_trail(view.desired_path, w_d[:2] if _finite(w_d) else None))
    lt = ns(t)
    out = []
    if scene_hz is None or view.last_scene is None or t - view.last_scene >= 1.0 / scene_hz - 1e-9:
        view = replace(view, last_scene=t)
        out.append(Out(TOPIC_SCENE, scene_update(build, doc, s, view, t), lt))
    tf = transforms(s, t)
    if tf is not None:
        out.append(Out(TOPIC_TF, tf, lt))
    out.append(Out(TOPIC_SIGNALS, signals(doc, s, t), lt))
    out.append(Out(TOPIC_TELEMETRY, json_safe(doc), lt))
    return out, view


def _plan(detail) -> tuple:
    pts = detail.get("points") if isinstance(detail, dict) else None
    if not isinstance(pts, list):
        return ()
    return tuple((p[0], p[1], p[2]) for p in pts
                 if isinstance(p, list) and len(p) == 3 and all(_num(x) is not None for x in p))


def _log_level(doc: dict):
    kind = str(doc.get("kind", ""))
    detail = doc.get("detail") if isinstance(doc.get("detail"), dict) else {}
    if kind in _ERROR_KINDS or (kind == "state" and detail.get("to") in ("ESTOP", "FAULT")):
        return fm.LogLevel.Error
    if kind in _WARNING_KINDS or (kind == "state" and detail.get("to") == "STOPPED"):
        return fm.LogLevel.Warning
    if kind in _DEBUG_KINDS:
        return fm.LogLevel.Debug
    return fm.LogLevel.Info


def event_messages(view: View, doc: dict) -> tuple[list[Out], View]:
    """One event document {"t", "kind", "msg", "state", "detail"} -> (a foxglove.Log on /amr/log, next view).
    The log's name is amrd.<kind>; a non-empty detail is appended to the message as JSON. A 'plan' event
    (the desired head path ahead) is no log line: it replaces the view's plan."""
    tb, t = view.timebase.event(_num(doc.get("t")), _num(doc.get("t_wall")))
    view = replace(view, timebase=tb)
    if doc.get("kind") == "plan":
        return [], replace(view, plan=_plan(doc.get("detail")))
    msg = str(doc.get("msg", ""))
    detail = doc.get("detail")
    if isinstance(detail, dict) and detail:
        msg += "  " + json.dumps(json_safe(detail), separators=(",", ":"), default=str)
    log = fm.Log(timestamp=_ts(t), level=_log_level(doc), message=msg, name=f"amrd.{doc.get('kind', 'event')}")
    return [Out(TOPIC_LOG, log, ns(t))], view
