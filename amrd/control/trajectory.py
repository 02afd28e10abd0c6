"""Desired head trajectories w_d(t) and their derivatives.

The body trails the head in +e(theta_h) (docs/design.md §Model), so moving head-first means travelling
along e(theta_h + pi). Each trajectory maps absolute time t [s] to (w_d (3,), w_d_dot (3,)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Hold:
    """Stay at w0."""

    w0: tuple[float, float, float]

    def __call__(self, t: float):
        return np.asarray(self.w0, dtype=float), np.zeros(3)

    def describe(self) -> dict:
        return {"type": "hold", "w0": list(self.w0)}


@dataclass(frozen=True)
class Line:
    """Straight line from w0 at t0, head-first at `speed` [m/s], attitude kept. The paper's w_d = [0.01t, 0, pi]
    is Line((0, 0, pi), t0=0, speed=0.01)."""

    w0: tuple[float, float, float]
    t0: float
    speed: float

    def __call__(self, t: float):
        x0, y0, th = self.w0
        c, s = math.cos(th + math.pi), math.sin(th + math.pi)
        tau = t - self.t0
        wd = np.array([x0 + self.speed * tau * c, y0 + self.speed * tau * s, th])
        return wd, np.array([self.speed * c, self.speed * s, 0.0])

    def describe(self) -> dict:
        return {"type": "line", "w0": list(self.w0), "t0": self.t0, "speed": self.speed}


@dataclass(frozen=True)
class Arc:
    """Circular arc from w0 at t0, head-first at `speed` [m/s] on a circle of `radius` [m];
    `radius` > 0 turns left (counter-clockwise), < 0 turns right."""

    w0: tuple[float, float, float]
    t0: float
    speed: float
    radius: float

    def __call__(self, t: float):
        x0, y0, th0 = self.w0
        om = self.speed / self.radius  # heading rate
        tau = t - self.t0
        psi0 = th0 + math.pi  # direction of travel
        psi = psi0 + om * tau
        # centre to the left of travel for radius > 0
        cx, cy = x0 - self.radius * math.sin(psi0), y0 + self.radius * math.cos(psi0)
        x, y = cx + self.radius * math.sin(psi), cy - self.radius * math.cos(psi)
        wd = np.array([x, y, th0 + om * tau])
        return wd, np.array([self.speed * math.cos(psi), self.speed * math.sin(psi), om])

    def describe(self) -> dict:
        return {"type": "arc", "w0": list(self.w0), "t0": self.t0, "speed": self.speed, "radius": self.radius}


PAPER_SPEED = 0.01  # [m/s], section 4


def paper_trajectory() -> Line:
    """Section 4: w_d = [0.01 t, 0, pi]."""
    return Line((0.0, 0.0, math.pi), 0.0, PAPER_SPEED)


TRAJECTORY_TYPES = ("line", "arc", "paper", "hold", "path", "waypoints")


def from_spec(spec: dict, w0, t0: float = 0.0):
    """The trajectory that a spec names (a validated `trajectory` command, a HIL scenario's reference),
    starting from the pose w0 at time t0:
      line   Line(w0, t0, spec["speed"])
      arc    Arc(w0, t0, spec["speed"], spec["radius"])
      paper  section 4's w_d = [0.01 t, 0, pi], a head-first line at PAPER_SPEED: anchored at w0, so that
             a start anywhere else never commands a jump back to the origin
      hold   Hold(w0)
      path       Path through the samples spec["points"] = [[t, x, y, theta], ...] (`path_from_spec`)
      waypoints  Path through spec["points"] = [[x, y], ...] or [[x, y, theta], ...] at spec["speed"]
    Raises ValueError for any other type."""
    w0 = tuple(float(x) for x in w0)
    typ = spec.get("type")
    if typ == "line":
        return Line(w0, t0, float(spec["speed"]))
    if typ == "arc":
        return Arc(w0, t0, float(spec["speed"]), float(spec["radius"]))
    if typ == "paper":
        return Line(w0, t0, PAPER_SPEED)
    if typ == "hold":
        return Hold(w0)
    if typ in ("path", "waypoints"):
        return path_from_spec(spec, w0, t0)
    raise ValueError(f"trajectory type: got {typ!r}, expected one of {', '.join(TRAJECTORY_TYPES)}")


# --------------------------------------------------------------------------- paths a user brings
MAX_PATH_POINTS = 1000  # samples of a path (the inline command document stays under the payload limit)
DEFAULT_MAX_STEP_M = 0.05  # [m] largest distance between two successive samples (else: a jump)
DEFAULT_MAX_STEP_RAD = 0.5  # [rad] largest heading change between two successive samples


def _natural_spline_m(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivatives M (N, c) of the natural cubic spline through (t_i, y_i) (M_0 = M_{N-1} = 0):
    the tridiagonal system h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (s_i - s_{i-1}),
    s_i = (y_{i+1} - y_i) / h_i, solved by the Thomas algorithm."""
    N = t.shape[0]
    M = np.zeros_like(y)
    if N < 3:
        return M
    h = np.diff(t)
    s = np.diff(y, axis=0) / h[:, None]
    a = h[:-1]  # sub-diagonal of the interior rows
    b = 2.0 * (h[:-1] + h[1:])
    c = h[1:]
    d = 6.0 * (s[1:] - s[:-1])
    cp = np.empty_like(b)
    dp = np.empty_like(d)
    cp[0], dp[0] = c[0] / b[0], d[0] / b[0]
    for i in range(1, b.shape[0]):
        den = b[i] - a[i] * cp[i - 1]
        cp[i] = c[i] / den
        dp[i] = (d[i] - a[i] * dp[i - 1]) / den
    x = np.empty_like(d)
    x[-1] = dp[-1]
    for i in range(b.shape[0] - 2, -1, -1):
        x[i] = dp[i] - cp[i] * x[i + 1]
    M[1:-1] = x
    return M


@dataclass(frozen=True, eq=False)
class Path:
    """w_d(t) through samples (t_i, x_i, y_i, theta_i): the natural cubic spline of each coordinate
    (C2: w_d and w_d_dot continuous inside the samples), theta unwrapped before the fit. t is motion time
    shifted by t0 (the start of the trajectory): w_d(t) = S(t - t0). Before the first sample it holds the
    first, after the last it holds the last (w_d_dot = 0)."""

    t: np.ndarray  # (N,) strictly increasing [s]
    w: np.ndarray  # (N, 3) [m, m, rad], theta unwrapped
    t0: float = 0.0
    kind: str = "path"
    M: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        if self.M is None:
            object.__setattr__(self, "M", _natural_spline_m(self.t, self.w))

    def __call__(self, t: float):
        tau = float(t) - self.t0
        ts, w = self.t, self.w
        if tau <= ts[0]:
            return w[0].copy(), np.zeros(3)
        if tau >= ts[-1]:
            return w[-1].copy(), np.zeros(3)
        i = int(np.searchsorted(ts, tau, side="right")) - 1
        return self._eval(i, tau)

    def _eval(self, i: int, tau: float):
        ts, w, M = self.t, self.w, self.M
        h = ts[i + 1] - ts[i]
        a = (ts[i + 1] - tau) / h
        b = (tau - ts[i]) / h
        wd = a * w[i] + b * w[i + 1] + ((a ** 3 - a) * M[i] + (b ** 3 - b) * M[i + 1]) * h * h / 6.0
        wd_dot = (w[i + 1] - w[i]) / h + ((1.0 - 3.0 * a * a) * M[i] + (3.0 * b * b - 1.0) * M[i + 1]) * h / 6.0
        return wd, wd_dot

    def max_speed(self) -> tuple[float, int]:
        """Largest |(x_dot, y_dot)| of the spline at the samples and the middle of every interval, and the
        interval i (samples i, i+1) where it is reached."""
        best, at = 0.0, 0
        for i in range(self.t.shape[0] - 1):
            for tau in (self.t[i], 0.5 * (self.t[i] + self.t[i + 1]), self.t[i + 1]):
                v = float(np.hypot(*self._eval(i, tau)[1][:2]))
                if v > best:
                    best, at = v, i
        return best, at

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def describe(self) -> dict:
        return {"type": self.kind, "points": int(self.t.shape[0]), "t0": self.t0, "duration_s": self.duration,
                "start": [float(x) for x in self.w[0]], "end": [float(x) for x in self.w[-1]]}


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def _rows(points, width: tuple[int, ...], what: str) -> np.ndarray:
    if not isinstance(points, (list, tuple, np.ndarray)) or len(points) == 0:
        raise ValueError(f"{what}: got {type(points).__name__}, expected a non-empty list of rows")
    if len(points) > MAX_PATH_POINTS:
        raise ValueError(f"{what}: {len(points)} rows, at most {MAX_PATH_POINTS}; resample the path more coarsely")
    out = []
    n0 = None
    for i, row in enumerate(points):
        if not isinstance(row, (list, tuple, np.ndarray)) or len(row) not in width:
            raise ValueError(f"{what}[{i}]: got {row!r:.60}, expected {' or '.join(map(str, width))} numbers")
        if n0 is None:
            n0 = len(row)
        elif len(row) != n0:
            raise ValueError(f"{what}[{i}]: {len(row)} numbers, but {what}[0] has {n0}; every row needs the same columns")
        vals = []
        for x in row:
            if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)) or not math.isfinite(x):
                raise ValueError(f"{what}[{i}]: got {x!r:.30}, expected finite numbers")
            if abs(x) > 1e4:
                raise ValueError(f"{what}[{i}]: {x:g} beyond 1e4; coordinates in metres, times in seconds")
            vals.append(float(x))
        out.append(vals)
    return np.asarray(out, dtype=float)


def validate_path_samples(t, w, speed_max: float, what: str = "points", max_step_m: float = DEFAULT_MAX_STEP_M,
                          max_step_rad: float = DEFAULT_MAX_STEP_RAD, check_steps: bool = True) -> Path:
    """The Path through samples t (N,), w (N, 3) (theta any angle: successive headings are taken the short
    way round), or ValueError with one line naming the sample: time not strictly increasing, a jump (more
    than max_step_m or max_step_rad between two samples; skipped for waypoints, check_steps=False), a
    speed beyond speed_max = limits.wheel_rate * r_w between two samples or anywhere on the spline."""
    t = np.asarray(t, dtype=float)
    w = np.array(w, dtype=float)
    if t.shape[0] < 2:
        raise ValueError(f"{what}: {t.shape[0]} sample, expected at least 2")
    dt = np.diff(t)
    for i in np.flatnonzero(dt <= 0.0)[:1]:
        raise ValueError(f"{what}[{i + 1}]: t = {t[i + 1]:g} s is not after t = {t[i]:g} s of {what}[{i}]; "
                         "times must increase strictly")
    if t[0] < 0.0:
        raise ValueError(f"{what}[0]: t = {t[0]:g} s, expected >= 0 (seconds from the start of motion)")
    dth = _wrap(np.diff(w[:, 2]))
    w[1:, 2] = w[0, 2] + np.cumsum(dth)  # unwrapped
    step = np.hypot(*np.diff(w[:, :2], axis=0).T)
    if check_steps:
        for i in np.flatnonzero(step > max_step_m)[:1]:
            raise ValueError(f"{what}[{i + 1}]: a jump of {step[i]:.3g} m from {what}[{i}] (at most {max_step_m:g} m "
                             "between samples); sample the path more finely")
        for i in np.flatnonzero(np.abs(dth) > max_step_rad)[:1]:
            raise ValueError(f"{what}[{i + 1}]: a heading jump of {abs(dth[i]):.3g} rad from {what}[{i}] "
                             f"(at most {max_step_rad:g} rad between samples); sample the path more finely")
    v = step / dt
    for i in np.flatnonzero(v > speed_max * (1.0 + 1e-9))[:1]:
        raise ValueError(f"{what}[{i}..{i + 1}]: speed {v[i]:.3g} m/s beyond limits.wheel_rate * r_w = "
                         f"{speed_max:.3g} m/s; slow the path down")
    p = Path(t, w)
    vmax, i = p.max_speed()
    if vmax > speed_max * (1.0 + 1e-6):
        raise ValueError(f"{what}[{i}..{i + 1}]: the smoothed path reaches {vmax:.3g} m/s, beyond limits.wheel_rate "
                         f"* r_w = {speed_max:.3g} m/s; slow the path down or add samples")
    return p


def waypoint_samples(xy: np.ndarray, speed: float, what: str = "points") -> tuple[np.ndarray, np.ndarray]:
    """Times and poses of waypoints (N, 2) or (N, 3) travelled head-first at `speed` [m/s]: t_i the arc
    length of the polyline / speed; theta_i, when not given, the heading of travel + pi (the body trails
    the head in +e(theta_h)), at an inner waypoint the mean of the two adjacent segments' headings."""
    if not speed > 0.0:
        raise ValueError(f"{what}: speed {speed:g} m/s, expected > 0 for waypoints")
    if xy.shape[0] < 2:
        raise ValueError(f"{what}: {xy.shape[0]} waypoint, expected at least 2")
    seg = np.diff(xy[:, :2], axis=0)
    length = np.hypot(*seg.T)
    for i in np.flatnonzero(length < 1e-6)[:1]:
        raise ValueError(f"{what}[{i + 1}]: the same point as {what}[{i}]; waypoints must be distinct")
    t = np.concatenate([[0.0], np.cumsum(length)]) / speed
    if xy.shape[1] == 3:
        return t, xy.copy()
    head = np.unwrap(np.arctan2(-seg[:, 1], -seg[:, 0]))  # heading of travel + pi, in (-pi, pi] first
    th = np.empty(xy.shape[0])
    th[0], th[-1] = head[0], head[-1]
    th[1:-1] = 0.5 * (head[:-1] + head[1:])
    return t, np.column_stack([xy[:, :2], th])


def path_samples(spec: dict, what: str = "trajectory") -> tuple[np.ndarray, np.ndarray, bool]:
    """(t (N,), w (N, 3), check_steps) of a path or waypoints spec (points not yet validated)."""
    if spec.get("type") == "path":
        a = _rows(spec.get("points"), (4,), f"{what}.points")
        return a[:, 0], a[:, 1:4], True
    a = _rows(spec.get("points"), (2, 3), f"{what}.points")
    t, w = waypoint_samples(a, float(spec.get("speed", 0.0)), f"{what}.points")
    return t, w, False


def to_start_frame(w: np.ndarray, w0) -> np.ndarray:
    """Samples (N, 3) given in the head's frame at the start (frame "start") -> the world frame: the file's +x
    axis along the head's direction of travel θ_h - π (the body trails in +e(θ_h)), +y to its left, the first
    point placed at the head. A path along +x (θ = π) thus starts at w0 with the head's attitude; the path's
    shape and its attitudes relative to that axis are kept (a rigid motion by the head's pose, not by the
    path's own first attitude)."""
    d = float(w0[2]) - math.pi  # rotation: file frame (+x ahead of the head) -> world
    c, s = math.cos(d), math.sin(d)
    rel = w[:, :2] - w[0, :2]
    out = np.empty_like(w)
    out[:, 0] = w0[0] + c * rel[:, 0] - s * rel[:, 1]
    out[:, 1] = w0[1] + s * rel[:, 0] + c * rel[:, 1]
    out[:, 2] = w[:, 2] + d
    return out


def path_from_spec(spec: dict, w0, t0: float = 0.0, speed_max: float = math.inf, what: str = "trajectory") -> Path:
    """The Path of a spec {"type": "path", "points": [[t, x, y, theta], ...]} or {"type": "waypoints",
    "points": [[x, y(, theta)], ...], "speed": v}, with "frame": "world" (default: the points are mocap
    coordinates) or "start" (the points in the head's frame at the start: +x ahead, +y left, the first point at
    the head; to_start_frame).
    Times are seconds from the start of the trajectory (t0). ValueError (one line) on bad points."""
    t, w, steps = path_samples(spec, what)
    frame = spec.get("frame", "world")
    if frame not in ("world", "start"):
        raise ValueError(f"{what}.frame: got {frame!r}, expected 'world' or 'start'")
    p = validate_path_samples(t, w, speed_max, f"{what}.points", check_steps=steps)
    wv = to_start_frame(p.w, w0) if frame == "start" else p.w
    return Path(p.t, wv, t0=float(t0), kind=spec["type"], M=None if frame == "start" else p.M)
