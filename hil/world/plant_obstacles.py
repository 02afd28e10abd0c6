"""The plant's obstacles: kinematic circle bodies moving at constant velocity (optionally repeating their pass
relative to the robot) or following a track, teleported by the `jump` fault."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amrd.extras import require

from hil.world import chipmunk as cm

pymunk = require("pymunk", "hil", "the HIL plant")

ROBOT_CAT = 0b01
OBST_CAT = 0b10


@dataclass
class ObstacleSpec:
    id: str
    p0: tuple[float, float]
    vel: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.03
    t0: float = 0.0  # time at which the obstacle is at p0
    repeat_s: float | None = None  # restart the pass every repeat_s seconds (soak), following the robot
    track: object = None  # an amrd.sim.obstacle_paths.Track with points: the body follows track.at(motion time)


class Obstacles:
    """The obstacle bodies of `specs` in `space` (with collision shapes when `physical`)."""

    def __init__(self, space: pymunk.Space, specs, physical: bool, on_contact=None):
        self.space = space
        self.specs = list(specs)
        self.bodies: list[pymunk.Body] = []
        self.origin: list[np.ndarray] = []
        self.pass_start: list[float] = []
        self.track_origin: float | None = None  # plant time of the motion's start; None: tracks held at t = 0
        for o in self.specs:
            ob = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            if o.track is not None:
                p = o.track.at(0.0)[0]
                ob.position = (float(p[0]), float(p[1]))
            else:
                ob.position = (o.p0[0] - o.vel[0] * o.t0, o.p0[1] - o.vel[1] * o.t0)
                ob.velocity = tuple(o.vel)
            space.add(ob)
            if physical:
                c = pymunk.Circle(ob, o.radius)
                c.filter = pymunk.ShapeFilter(categories=OBST_CAT, mask=ROBOT_CAT)
                c.collision_type = 2
                c.friction = 0.3
                space.add(c)
            self.bodies.append(ob)
            self.origin.append(np.array(ob.position, dtype=float) if o.track is not None else np.array(o.p0, dtype=float))
            self.pass_start.append(0.0)
        self.origin_track = [o.copy() for o in self.origin]
        if physical and self.specs and on_contact is not None:
            space.on_collision(2, None, begin=on_contact)

    def positions(self) -> np.ndarray:
        if not self.bodies:
            return np.zeros((0, 2))
        return np.array([cm.position(o) for o in self.bodies])

    def velocities(self) -> np.ndarray:
        if not self.bodies:
            return np.zeros((0, 2))
        return np.array([[o.velocity.x, o.velocity.y] for o in self.bodies])

    def jump(self, idx: int, dp) -> None:
        ob = self.bodies[idx]
        ob.position = (ob.position.x + float(dp[0]), ob.position.y + float(dp[1]))
        self.origin[idx] = self.origin[idx] + np.asarray(dp, dtype=float)
        self.space.reindex_shapes_for_body(ob)

    def update(self, t: float, h: float, shift) -> None:
        """Before a substep h at plant time t; shift() the robot's displacement from its start (a repeated pass
        restarts relative to where the robot is)."""
        for idx, o in enumerate(self.specs):
            ob = self.bodies[idx]
            if o.track is not None:
                # a kinematic body moved at the velocity that puts it on the track at the end of the substep
                if self.track_origin is None:
                    ob.velocity = (0.0, 0.0)
                    continue
                p = o.track.at(t + h - self.track_origin)[0] + self.origin[idx] - self.origin_track[idx]
                ob.velocity = ((p[0] - ob.position.x) / h, (p[1] - ob.position.y) / h)
                continue
            if o.repeat_s and t - self.pass_start[idx] >= o.repeat_s:
                self.pass_start[idx] = t
                p = self.origin[idx] + shift() - np.asarray(o.vel) * o.t0
                ob.position = (float(p[0]), float(p[1]))
                self.space.reindex_shapes_for_body(ob)
