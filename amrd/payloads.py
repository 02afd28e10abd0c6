"""Versioned JSON payloads of the zenoh interface (key space in docs/design.md §Conventions, documented in docs/zenoh-api.md).

Parsers (`parse_pose`, `parse_obstacles`, `parse_command`) never raise anything but `PayloadError`,
whose one-line message names the field and what was wrong. Types are strict: a bool is never a number,
an integer field refuses floats (`"v": true` and `"v": 1.0` are not version 1).
Encoders produce compact UTF-8 JSON. Every payload carries "v": PAYLOAD_VERSION.

Keys (robot name R):
  amr/R/pose        in   {"v":1, "seq":int, "stamp":float, "w":[x, y, theta]}
  amr/R/obstacles   in   {"v":1, "seq":int, "stamp":float, "obstacles":[{"id":str, "p":[x, y], "vel":[vx, vy]?, "radius":m?}]}
  amr/R/state       out  telemetry (see `state_payload`)
  amr/R/event       out  {"v":1, "t":float, "kind":str, "msg":str, "detail":{...}}
  amr/R/cmd/<verb>  queryable; request body JSON (may be empty); reply {"v":1, "ok":bool, "result"|"error"}
  amr/R/config      out  the validated build document, published at start
  amr/R/alive       liveliness token
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from amrd.build.keyspace import ROBOT_NAME_RE, robot_name_problem  # noqa: F401  (part of the payloads' vocabulary)
from amrd.build.schema import is_integer, is_number, short
from amrd.control.trajectory import path_samples, validate_path_samples

PAYLOAD_VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_OBSTACLES = 32
MAX_COORD_M = 1e4
COMMAND_VERBS = ("start", "stop", "estop", "reset", "trajectory", "home", "jog", "status", "config")
JOG_MAX_S = 5.0  # the longest jog [s]
TRAJECTORY_TYPES = ("line", "arc", "hold", "paper", "path", "waypoints")
MAX_RADIUS_M = 1e4
MAX_OBSTACLE_RADIUS_M = 10.0


class PayloadError(ValueError):
    """A malformed payload; the message (one line) says which field and why."""


def keys(robot: str) -> dict[str, str]:
    """The key expressions of robot `robot`."""
    base = f"amr/{robot}"
    return {
        "pose": f"{base}/pose",
        "obstacles": f"{base}/obstacles",
        "state": f"{base}/state",
        "event": f"{base}/event",
        "cmd": f"{base}/cmd",
        "config": f"{base}/config",
        "alive": f"{base}/alive",
    }


def loads(data: bytes | str | None, what: str) -> dict:
    """Parse a JSON object; empty means {}."""
    if data is None:
        return {}
    if isinstance(data, (bytes, bytearray, memoryview)):
        if len(data) > MAX_PAYLOAD_BYTES:
            raise PayloadError(f"{what}: payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}")
        try:
            data = bytes(data).decode("utf-8")
        except UnicodeDecodeError as e:
            raise PayloadError(f"{what}: payload is not UTF-8 ({e.reason} at byte {e.start})") from None
    if not data.strip():
        return {}
    try:
        doc = _DECODER.decode(data)
    except json.JSONDecodeError as e:
        raise PayloadError(f"{what}: malformed JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    except RecursionError:
        raise PayloadError(f"{what}: JSON nested too deeply") from None
    except _DuplicateKey as e:
        raise PayloadError(f"{what}: field {short(e.args[0])} appears twice; send each field once") from None
    except ValueError:  # an integer literal beyond Python's digit limit
        raise PayloadError(f"{what}: a number literal is too long") from None
    if not isinstance(doc, dict):
        raise PayloadError(f"{what}: expected a JSON object, got {type(doc).__name__}")
    return doc


class _DuplicateKey(Exception):
    pass


def _unique_object(pairs: list) -> dict:
    doc = dict(pairs)
    if len(doc) != len(pairs):
        seen = set()
        for k, _ in pairs:
            if k in seen:
                raise _DuplicateKey(k)
            seen.add(k)
    return doc


def _nan(_constant: str) -> float:
    return float("nan")


# json.loads with these hooks would build a decoder and its scanner on every call: one, made once (the same
# parse: NaN / Infinity as NaN, a key twice refused)
_DECODER = json.JSONDecoder(parse_constant=_nan, object_pairs_hook=_unique_object)


def dumps(doc: dict) -> bytes:
    return json.dumps(doc, separators=(",", ":"), allow_nan=False, default=_default).encode()


def _default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"cannot encode {type(o).__name__}")


def check_version(doc: dict, what: str) -> None:
    """doc["v"] is the integer PAYLOAD_VERSION (not true, not 1.0)."""
    v = doc.get("v")
    if not (is_integer(v) and v == PAYLOAD_VERSION):
        got = "missing" if "v" not in doc else f"got {type(v).__name__} {short(v)}"
        raise PayloadError(f"{what}.v: {got}, expected the integer {PAYLOAD_VERSION}")


def number(doc: dict, key: str, what: str, lo: float = -math.inf, hi: float = math.inf, required: bool = True,
           default: float | None = None) -> float | None:
    """A finite number in [lo, hi] at doc[key]."""
    if key not in doc:
        if required:
            raise PayloadError(f"{what}.{key}: missing")
        return default
    return _finite(doc[key], f"{what}.{key}", lo, hi)


def _finite(x: Any, where: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """The one check of a number field: not a bool, finite, in [lo, hi]."""
    if not is_number(x):
        raise PayloadError(f"{where}: got {type(x).__name__} {short(x)}, expected a number")
    try:
        x = float(x)
    except OverflowError:  # an int beyond the float range
        raise PayloadError(f"{where}: got an integer of {x.bit_length()} bits, expected a finite number") from None
    if not math.isfinite(x):
        raise PayloadError(f"{where}: got {x!r}, expected a finite number")
    if not lo <= x <= hi:
        raise PayloadError(f"{where}: got {x!r}, expected a value in [{lo}, {hi}]")
    return x


def vector(doc: dict, key: str, what: str, n: int, bound: float = MAX_COORD_M, required: bool = True):
    if key not in doc:
        if required:
            raise PayloadError(f"{what}.{key}: missing")
        return None
    x = doc[key]
    if not isinstance(x, list) or len(x) != n:
        raise PayloadError(f"{what}.{key}: got {short(x)}, expected a list of {n} numbers")
    return [_finite(xi, f"{what}.{key}[{i}]", -bound, bound) for i, xi in enumerate(x)]


def integer(doc: dict, key: str, what: str, lo: int, hi: int, required: bool = True, default: int | None = None):
    if key not in doc:
        if required:
            raise PayloadError(f"{what}.{key}: missing")
        return default
    x = doc[key]
    if not is_integer(x):
        raise PayloadError(f"{what}.{key}: got {type(x).__name__} {short(x)}, expected an integer")
    if not lo <= x <= hi:
        raise PayloadError(f"{what}.{key}: got {short(x)}, expected an integer in [{lo}, {hi}]")
    return x


def only_keys(doc: dict, allowed: set[str], what: str) -> None:
    extra = sorted(set(doc) - allowed)
    if extra:
        shown = ", ".join(short(k, 30) for k in extra[:3]) + (f" and {len(extra) - 3} more" if len(extra) > 3 else "")
        raise PayloadError(f"{what}: unknown field(s) {shown}; expected only {', '.join(sorted(allowed))}")


def parse_pose(data) -> dict:
    """-> {"seq": int, "stamp": float, "w": [x, y, theta]} (theta any finite angle; wrapped by the user)."""
    d = loads(data, "pose")
    check_version(d, "pose")
    only_keys(d, {"v", "seq", "stamp", "w"}, "pose")
    return {
        "seq": integer(d, "seq", "pose", 0, 2**63 - 1, required=False, default=0),
        "stamp": number(d, "stamp", "pose", 0.0, 1e12, required=False, default=0.0),
        "w": vector(d, "w", "pose", 3),
    }


def parse_obstacles(data) -> dict:
    """-> {"seq", "stamp", "obstacles": [{"id", "p": [x, y], "vel": [vx, vy] | None, "radius": m}]}
    (radius optional, default 0: a point; the cost measures d_i to the obstacle's edge)"""
    d = loads(data, "obstacles")
    check_version(d, "obstacles")
    only_keys(d, {"v", "seq", "stamp", "obstacles"}, "obstacles")
    obs = d.get("obstacles")
    if not isinstance(obs, list):
        raise PayloadError(f"obstacles.obstacles: got {short(obs)}, expected a list")
    if len(obs) > MAX_OBSTACLES:
        raise PayloadError(f"obstacles.obstacles: {len(obs)} entries, at most {MAX_OBSTACLES}")
    out = []
    for i, o in enumerate(obs):
        w = f"obstacles.obstacles[{i}]"
        if not isinstance(o, dict):
            raise PayloadError(f"{w}: got {short(o)}, expected an object")
        only_keys(o, {"id", "p", "vel", "radius"}, w)
        oid = o.get("id", str(i))
        if not isinstance(oid, str) or len(oid) > 64:
            raise PayloadError(f"{w}.id: got {short(oid)}, expected a string of at most 64 characters")
        out.append({"id": oid, "p": vector(o, "p", w, 2), "vel": vector(o, "vel", w, 2, bound=100.0, required=False),
                    "radius": number(o, "radius", w, 0.0, MAX_OBSTACLE_RADIUS_M, required=False, default=0.0)})
    return {
        "seq": integer(d, "seq", "obstacles", 0, 2**63 - 1, required=False, default=0),
        "stamp": number(d, "stamp", "obstacles", 0.0, 1e12, required=False, default=0.0),
        "obstacles": out,
    }


@dataclass(frozen=True)
class CommandLimits:
    """The build's bounds on command arguments: |speed| <= speed_max [m/s] (wheel_rate_max r_w),
    radius_min <= |radius| <= MAX_RADIUS_M [m] (radius_min = 2 l: the head turns about a point off the body)."""

    speed_max: float
    radius_min: float
    n_joints: int = 0  # joints a jog may name (1..n_joints)
    manual_rate_max: float = math.inf  # [rad/s] the highest home / jog joint rate (amrd.control.manual)


def _manual_args(verb: str, doc: dict, what: str, limits: CommandLimits) -> dict:
    """home {"rate": rad/s (optional)}; jog {"joint": 1..n, "rate": rad/s (signed, not 0), "duration": s}."""
    r_max = limits.manual_rate_max
    if verb == "home":
        only_keys(doc, {"v", "rate"}, what)
        rate = number(doc, "rate", what, 0.0, r_max, required=False)
        if rate is not None and rate <= 0.0:
            raise PayloadError(f"{what}.rate: got {rate!r}, expected a rate > 0 rad/s")
        return {} if rate is None else {"rate": rate}
    only_keys(doc, {"v", "joint", "rate", "duration"}, what)
    joint = integer(doc, "joint", what, 1, max(1, limits.n_joints))
    rate = number(doc, "rate", what, -r_max, r_max)
    if rate == 0.0:
        raise PayloadError(f"{what}.rate: got 0, expected a signed rate in rad/s (+ or -)")
    duration = number(doc, "duration", what, 0.0, JOG_MAX_S, required=False, default=1.0)
    if duration <= 0.0:
        raise PayloadError(f"{what}.duration: got {duration!r}, expected a time in (0, {JOG_MAX_S:g}] s")
    return {"joint": joint, "rate": rate, "duration": duration}


def parse_command(verb: Any, payload, limits: CommandLimits) -> dict:
    """A cmd/<verb> request (raw body) -> its arguments; raises PayloadError with a one-line message."""
    check_verb(verb)
    return validate_command(verb, loads(payload, f"cmd/{verb}"), limits)


def check_verb(verb: Any) -> None:
    if not isinstance(verb, str) or verb not in COMMAND_VERBS:
        raise PayloadError(f"unknown verb {short(verb, 30)}; expected one of {', '.join(COMMAND_VERBS)}")


def validate_command(verb: Any, doc: dict, limits: CommandLimits) -> dict:
    """The arguments of command `verb` with request body `doc` (a parsed JSON object; "v" optional but,
    if present, the integer PAYLOAD_VERSION). `start` takes {"force": true} (start although the build's
    calibration is marked unverified); `trajectory` takes:
      {"type": "hold" | "paper"}
      {"type": "line", "speed": m/s}
      {"type": "arc", "speed": m/s, "radius": m (+ = to the left)}
      {"type": "path", "points": [[t, x, y, theta], ...], "frame": "world" | "start"}
      {"type": "waypoints", "points": [[x, y], ...] | [[x, y, theta], ...], "speed": m/s, "frame": ...}
    (a path: times strictly increasing, no jump between samples, speed within speed_max; see
    amrd.control.trajectory.path_from_spec and docs/zenoh-api.md)
    Raises PayloadError naming the verb, the field and what to send instead."""
    check_verb(verb)
    what = f"cmd/{verb}"
    if not isinstance(doc, dict):
        raise PayloadError(f"{what}: got {type(doc).__name__}, expected a JSON object")
    if "v" in doc:
        check_version(doc, what)
    if verb == "start":
        only_keys(doc, {"v", "force"}, what)
        if "force" not in doc:
            return {}
        if not isinstance(doc["force"], bool):
            raise PayloadError(f"{what}.force: got {short(doc['force'])}, expected true or false")
        return {"force": doc["force"]}
    if verb in ("home", "jog"):
        return _manual_args(verb, doc, what, limits)
    if verb != "trajectory":
        only_keys(doc, {"v"}, what)
        return {}
    typ = doc.get("type")
    if not isinstance(typ, str) or typ not in TRAJECTORY_TYPES:
        got = "missing" if "type" not in doc else f"got {short(typ)}"
        raise PayloadError(f"{what}.type: {got}, expected one of {', '.join(TRAJECTORY_TYPES)}")
    if typ in ("hold", "paper"):
        only_keys(doc, {"v", "type"}, what)
        return {"type": typ}
    if typ in ("path", "waypoints"):
        return _path_command(doc, typ, what, limits)
    if typ == "line":
        only_keys(doc, {"v", "type", "speed"}, what)
        return {"type": "line", "speed": number(doc, "speed", what, -limits.speed_max, limits.speed_max)}
    only_keys(doc, {"v", "type", "speed", "radius"}, what)
    speed = number(doc, "speed", what, -limits.speed_max, limits.speed_max)
    radius = number(doc, "radius", what, -MAX_RADIUS_M, MAX_RADIUS_M)
    if abs(radius) < limits.radius_min:
        raise PayloadError(f"{what}.radius: got {radius!r}, expected |radius| >= {limits.radius_min:g} m (2 l) "
                           f"and <= {MAX_RADIUS_M:g} m")
    return {"type": "arc", "speed": speed, "radius": radius}


def _path_command(doc: dict, typ: str, what: str, limits: CommandLimits) -> dict:
    """A path or waypoints trajectory, validated on its own (the frame moves it rigidly, which keeps its
    times, steps and speeds): the normalized document for `from_spec`."""

    keys = {"v", "type", "points", "frame"} | ({"speed"} if typ == "waypoints" else set())
    only_keys(doc, keys, what)
    out: dict[str, Any] = {"type": typ}
    if typ == "waypoints":
        out["speed"] = number(doc, "speed", what, 1e-6, limits.speed_max)
    frame = doc.get("frame", "world")
    if frame not in ("world", "start"):
        raise PayloadError(f"{what}.frame: got {short(frame)}, expected 'world' or 'start'")
    out["frame"] = frame
    try:
        t, w, steps = path_samples({**out, "points": doc.get("points")}, what)
        validate_path_samples(t, w, limits.speed_max, f"{what}.points", check_steps=steps)
    except ValueError as e:
        raise PayloadError(str(e)) from None
    out["points"] = [[float(x) for x in row] for row in doc["points"]]
    return out


def pose_payload(w, seq: int, stamp: float) -> bytes:
    return dumps({"v": PAYLOAD_VERSION, "seq": int(seq), "stamp": float(stamp), "w": [float(x) for x in w]})


def obstacles_payload(positions, seq: int, stamp: float, ids=None, velocities=None, radii=None) -> bytes:
    obs = []
    for i, p in enumerate(positions):
        o: dict[str, Any] = {"id": ids[i] if ids else f"o{i}", "p": [float(p[0]), float(p[1])]}
        if velocities is not None:
            o["vel"] = [float(velocities[i][0]), float(velocities[i][1])]
        if radii is not None:
            o["radius"] = float(radii[i])
        obs.append(o)
    return dumps({"v": PAYLOAD_VERSION, "seq": int(seq), "stamp": float(stamp), "obstacles": obs})


def reply_ok(result: Any = None) -> bytes:
    return dumps({"v": PAYLOAD_VERSION, "ok": True, "result": result if result is not None else {}})


def reply_err(error: str) -> bytes:
    return dumps({"v": PAYLOAD_VERSION, "ok": False, "error": str(error)})


def event_payload(t: float, kind: str, msg: str, detail: dict | None = None) -> bytes:
    return dumps({"v": PAYLOAD_VERSION, "t": float(t), "kind": kind, "msg": msg, "detail": detail or {}})
