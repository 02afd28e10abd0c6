"""Motion-capture emulator: the head pose and the obstacles, published over zenoh.

Samples are taken from the plant's ground truth at `rate_hz` on the caller's clock (virtual time in
lock-step, monotonic in real time), corrupted with seeded Gaussian noise, dropped in seeded dropouts (one
starts at a sample with probability `dropout` and lasts a geometric number of samples of mean
`dropout_frames`: occluded markers) and during scheduled dropout windows, held back by `latency_s` plus a
half-normal jitter of std `latency_jitter_s` (in order, as a tracker delivers), and published on `amr/R/pose` and
`amr/R/obstacles` with the payloads of `amrd.payloads`. The time contract of docs/zenoh-api.md: "stamp" is the
capture time in UNIX seconds on `wall` (the host's time.time() in real time; in lock-step a `TiedWallClock` on
the virtual clock, the one the daemon judges with), "seq" strictly increasing.

The emulator does not own a thread: the runner calls `update(now)` (lock-step: once per control tick; real
time: from its mocap thread). `update` returns the highest pose sequence number published so far, which the
lock-step runner waits for on the daemon side (`hil.run.handshake`).
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from amrd import payloads
from amrd.runtime.clock import SystemWallClock

from hil.world.plant import Plant


@dataclass
class MocapParams:
    rate_hz: float = 100.0
    latency_s: float = 0.0
    noise_xy_m: float = 0.0
    noise_theta_rad: float = 0.0
    dropout: float = 0.0  # probability that a dropout starts at a sample
    dropout_frames: float = 1.0  # mean length of a dropout [samples] (geometric: markers occluded for a while)
    latency_jitter_s: float = 0.0  # std of the extra latency of a sample (half-normal; delivery stays in order)
    obstacle_noise_m: float = 0.0
    publish_obstacles: bool = True
    clock_offset_s: float = 0.0  # the mocap host's clock ahead (> 0) or behind (< 0) the robot's: added to every stamp


class Mocap:
    def __init__(self, plant: Plant, params: MocapParams, robot: str, session=None, seed: int = 0, wall=None):
        self.plant = plant
        self.wall = wall or SystemWallClock()
        self.p = params
        self.rng = np.random.default_rng(seed)
        self.keys = payloads.keys(robot)
        self.session = session
        self._pub_pose = session.declare_publisher(self.keys["pose"]) if session is not None else None
        self._pub_obs = session.declare_publisher(self.keys["obstacles"]) if session is not None else None
        self._next = None
        self._queue: collections.deque = collections.deque()  # (release_time, w, obstacles, capture stamp)
        self.seq = 0  # last pose seq published
        self.obs_seq = 0
        self.sampled = 0
        self.dropped = 0
        self.published = 0
        self.windows: list[tuple[float, float]] = []  # scheduled dropouts [t0, t1)
        self.extra_delay: list[tuple[float, float, float]] = []  # (t0, t1, delay_s) scheduled delays
        self.obstacle_offsets: dict[int, np.ndarray] = {}  # measured-position offsets (an obstacle "jump" in the data only)
        self.last_w = None
        self.last_stamp = None
        self._burst_left = 0  # samples still lost in the current dropout
        self._last_release = -math.inf

    def schedule_dropout(self, t0: float, t1: float) -> None:
        self.windows.append((float(t0), float(t1)))

    def schedule_delay(self, t0: float, t1: float, delay_s: float) -> None:
        self.extra_delay.append((float(t0), float(t1), float(delay_s)))

    def _dropped_now(self, now: float) -> bool:
        return any(a <= now < b for a, b in self.windows)

    def _delay(self, now: float) -> float:
        d = self.p.latency_s
        for a, b, x in self.extra_delay:
            if a <= now < b:
                d += x
        return d

    def sample(self, now: float) -> None:
        """Take one sample of the plant now (noise, dropout) and queue it for publication."""
        self.sampled += 1
        # draw the random numbers unconditionally so that dropouts do not shift the noise sequence
        nz = self.rng.normal(size=3)
        start = self.rng.random() < self.p.dropout
        burst = int(self.rng.geometric(1.0 / max(self.p.dropout_frames, 1.0)))
        jitter = abs(float(self.rng.normal())) * self.p.latency_jitter_s
        drop = self._burst_left > 0 or start
        if self._burst_left > 0:
            self._burst_left -= 1
        elif start:
            self._burst_left = burst - 1
        w = self.plant.w()
        w = w + nz * np.array([self.p.noise_xy_m, self.p.noise_xy_m, self.p.noise_theta_rad])
        w[2] = math.atan2(math.sin(w[2]), math.cos(w[2]))  # (-pi, pi], as a tracker reports it
        obs = self.plant.obstacle_positions().copy()
        if obs.shape[0] and self.p.obstacle_noise_m:
            obs = obs + self.rng.normal(scale=self.p.obstacle_noise_m, size=obs.shape)
        for i, off in self.obstacle_offsets.items():
            if i < obs.shape[0]:
                obs[i] = obs[i] + off
        if drop or self._dropped_now(now):
            self.dropped += 1
            return
        release = max(now + self._delay(now) + jitter, self._last_release)  # a tracker delivers in order
        self._last_release = release
        self._queue.append((release, w, obs, self.stamp_now()))

    def update(self, now: float) -> int:
        """Sample if due, publish what is due at `now`. Returns the last pose seq published."""
        self.sample_due(now)
        return self.publish_due(now)

    def sample_due(self, now: float) -> None:
        """The samples due at `now` (the part of `update` that reads the plant: a real-time caller holds the
        plant's lock for this alone)."""
        if self._next is None:
            self._next = now
        period = 1.0 / self.p.rate_hz
        k = 0
        while self._next <= now + 1e-9 and k < 1000:
            self.sample(now)
            self._next += period
            k += 1

    def publish_due(self, now: float) -> int:
        """Publish the queued samples released by `now` (encoded and sent without the plant's lock). Returns
        the last pose seq published."""
        while self._queue and self._queue[0][0] <= now + 1e-9:
            _, w, obs, stamp = self._queue.popleft()
            self.publish(w, obs, stamp)
        return self.seq

    def stamp_now(self) -> float:
        """Now on the mocap host's clock: the wall clock plus `clock_offset_s` (an unsynchronised host)."""
        return self.wall.now() + self.p.clock_offset_s

    def publish(self, w, obs, stamp: float | None = None) -> None:
        """Publish one sample captured at UNIX time `stamp` (default: now on the wall clock)."""
        stamp = self.stamp_now() if stamp is None else stamp
        if self.p.publish_obstacles and obs.shape[0] and self._pub_obs is not None:
            self.obs_seq += 1
            ids = [s.id for s in self.plant.obstacle_specs]
            self._pub_obs.put(payloads.obstacles_payload(obs, self.obs_seq, stamp, ids=ids,
                                                         radii=self.plant.obstacle_radii()))
        self.seq += 1
        if self._pub_pose is not None:
            self._pub_pose.put(payloads.pose_payload(w, self.seq, stamp))
        self.published += 1
        self.last_w = w
        self.last_stamp = stamp

    def publish_initial(self) -> None:
        """The plant's exact pose and obstacles as sample 0, not counted: the lock-step runner repeats it
        until the daemon's subscriber has it (zenoh sets its routes up in wall time)."""
        stamp = self.stamp_now()
        obs = self.plant.obstacle_positions()
        if self._pub_pose is not None:
            self._pub_pose.put(payloads.pose_payload(self.plant.w(), 0, stamp))
        if obs.shape[0] and self._pub_obs is not None:
            ids = [s.id for s in self.plant.obstacle_specs]
            self._pub_obs.put(payloads.obstacles_payload(obs, 0, stamp, ids=ids, radii=self.plant.obstacle_radii()))

    def close(self) -> None:
        for p in (self._pub_pose, self._pub_obs):
            if p is not None:
                try:
                    p.undeclare()
                except Exception:
                    pass
        self._pub_pose = self._pub_obs = None
