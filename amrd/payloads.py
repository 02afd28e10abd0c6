"""Versioned JSON payloads of the zenoh interface (key space in docs/design.md §Conventions, documented in docs/zenoh-api.md).

Parsers never raise anything but `PayloadError`, whose message names the field and what was wrong.
Encoders produce compact UTF-8 JSON. Every payload carries "v": PAYLOAD_VERSION.

Keys (robot name R):
  amr/R/pose        in   {"v":1, "seq":int, "stamp":float, "w":[x, y, theta]}
  amr/R/obstacles   in   {"v":1, "seq":int, "stamp":float, "obstacles":[{"id":str, "p":[x, y], "vel":[vx, vy]?}]}
  amr/R/state       out  telemetry (see `state_payload`)
  amr/R/event       out  {"v":1, "t":float, "kind":str, "msg":str, "detail":{...}}
  amr/R/cmd/<verb>  queryable; request body JSON (may be empty); reply {"v":1, "ok":bool, "result"|"error"}
  amr/R/config      out  the validated build document, published at start
  amr/R/alive       liveliness token
"""
from __future__ import annotations

import json
import math
from typing import Any

PAYLOAD_VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_OBSTACLES = 32
MAX_COORD_M = 1e4


class PayloadError(ValueError):
    """A malformed payload; the message says which field and why."""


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
        doc = json.loads(data, parse_constant=lambda c: float("nan"))
    except json.JSONDecodeError as e:
        raise PayloadError(f"{what}: malformed JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    except RecursionError:
        raise PayloadError(f"{what}: JSON nested too deeply") from None
    if not isinstance(doc, dict):
        raise PayloadError(f"{what}: expected a JSON object, got {type(doc).__name__}")
    return doc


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
    v = doc.get("v")
    if v != PAYLOAD_VERSION:
        raise PayloadError(f"{what}.v: got {v!r}, expected {PAYLOAD_VERSION}")


def number(doc: dict, key: str, what: str, lo: float = -math.inf, hi: float = math.inf, required: bool = True,
           default: float | None = None) -> float | None:
    """A finite number in [lo, hi] at doc[key]."""
    if key not in doc:
        if required:
            raise PayloadError(f"{what}.{key}: missing")
        return default
    x = doc[key]
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise PayloadError(f"{what}.{key}: got {type(x).__name__} {x!r}, expected a number")
    x = float(x)
    if not math.isfinite(x):
        raise PayloadError(f"{what}.{key}: got {x!r}, expected a finite number")
    if not lo <= x <= hi:
        raise PayloadError(f"{what}.{key}: got {x!r}, expected a value in [{lo}, {hi}]")
    return x


def vector(doc: dict, key: str, what: str, n: int, bound: float = MAX_COORD_M, required: bool = True):
    if key not in doc:
        if required:
            raise PayloadError(f"{what}.{key}: missing")
        return None
    x = doc[key]
    if not isinstance(x, list) or len(x) != n:
        raise PayloadError(f"{what}.{key}: got {x!r}, expected a list of {n} numbers")
    out = []
    for i, xi in enumerate(x):
        if isinstance(xi, bool) or not isinstance(xi, (int, float)):
            raise PayloadError(f"{what}.{key}[{i}]: got {type(xi).__name__} {xi!r}, expected a number")
        xi = float(xi)
        if not math.isfinite(xi):
            raise PayloadError(f"{what}.{key}[{i}]: got {xi!r}, expected a finite number")
        if abs(xi) > bound:
            raise PayloadError(f"{what}.{key}[{i}]: got {xi!r}, expected |value| <= {bound}")
        out.append(xi)
    return out


def integer(doc: dict, key: str, what: str, lo: int, hi: int, required: bool = True, default: int | None = None):
    if key not in doc:
        if required:
            raise PayloadError(f"{what}.{key}: missing")
        return default
    x = doc[key]
    if isinstance(x, bool) or not isinstance(x, int):
        raise PayloadError(f"{what}.{key}: got {type(x).__name__} {x!r}, expected an integer")
    if not lo <= x <= hi:
        raise PayloadError(f"{what}.{key}: got {x}, expected an integer in [{lo}, {hi}]")
    return x


def only_keys(doc: dict, allowed: set[str], what: str) -> None:
    extra = sorted(set(doc) - allowed)
    if extra:
        raise PayloadError(f"{what}: unknown field(s) {', '.join(extra)}; expected {', '.join(sorted(allowed))}")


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
    """-> {"seq", "stamp", "obstacles": [{"id", "p": [x, y], "vel": [vx, vy] | None}]}"""
    d = loads(data, "obstacles")
    check_version(d, "obstacles")
    only_keys(d, {"v", "seq", "stamp", "obstacles"}, "obstacles")
    obs = d.get("obstacles")
    if not isinstance(obs, list):
        raise PayloadError(f"obstacles.obstacles: got {obs!r}, expected a list")
    if len(obs) > MAX_OBSTACLES:
        raise PayloadError(f"obstacles.obstacles: {len(obs)} entries, at most {MAX_OBSTACLES}")
    out = []
    for i, o in enumerate(obs):
        w = f"obstacles.obstacles[{i}]"
        if not isinstance(o, dict):
            raise PayloadError(f"{w}: got {o!r}, expected an object")
        only_keys(o, {"id", "p", "vel"}, w)
        oid = o.get("id", str(i))
        if not isinstance(oid, str) or len(oid) > 64:
            raise PayloadError(f"{w}.id: got {oid!r}, expected a string of at most 64 characters")
        out.append({"id": oid, "p": vector(o, "p", w, 2), "vel": vector(o, "vel", w, 2, bound=100.0, required=False)})
    return {
        "seq": integer(d, "seq", "obstacles", 0, 2**63 - 1, required=False, default=0),
        "stamp": number(d, "stamp", "obstacles", 0.0, 1e12, required=False, default=0.0),
        "obstacles": out,
    }


def pose_payload(w, seq: int, stamp: float) -> bytes:
    return dumps({"v": PAYLOAD_VERSION, "seq": int(seq), "stamp": float(stamp), "w": [float(x) for x in w]})


def obstacles_payload(positions, seq: int, stamp: float, ids=None, velocities=None) -> bytes:
    obs = []
    for i, p in enumerate(positions):
        o: dict[str, Any] = {"id": ids[i] if ids else f"o{i}", "p": [float(p[0]), float(p[1])]}
        if velocities is not None:
            o["vel"] = [float(velocities[i][0]), float(velocities[i][1])]
        obs.append(o)
    return dumps({"v": PAYLOAD_VERSION, "seq": int(seq), "stamp": float(stamp), "obstacles": obs})


def reply_ok(result: Any = None) -> bytes:
    return dumps({"v": PAYLOAD_VERSION, "ok": True, "result": result if result is not None else {}})


def reply_err(error: str) -> bytes:
    return dumps({"v": PAYLOAD_VERSION, "ok": False, "error": str(error)})


def event_payload(t: float, kind: str, msg: str, detail: dict | None = None) -> bytes:
    return dumps({"v": PAYLOAD_VERSION, "t": float(t), "kind": kind, "msg": msg, "detail": detail or {}})
