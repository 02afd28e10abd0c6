"""The selection worker's pipe as bytes: the records the control thread and the worker process exchange.

Three records, each one `Connection.send_bytes` message that starts with a 4-byte magic and a version byte
(little-endian throughout):

  request     pack_request(seq, pred, current) / unpack_request(buf, trajectory): a fixed header (seq, n,
              the number of obstacles k, whether obstacle_radius is there, t_k), then the float64 arrays w (3),
              phi (n), obstacles (k x 2), obstacle_vel (k x 2), obstacle_radius (k) if there, then the
              current mode's lifted axes as n bytes. The trajectory is not in it.
  trajectory  pack_trajectory(traj) / unpack_trajectory(buf): the trajectory object pickled, sent only when
              it is not the one the worker already has (before the request that uses it); the worker keeps
              the last one.
  result      pack_result(SelResult) / unpack_result(buf, n): seq, the mode's index, fallback, elapsed_ms,
              lifted as n bytes, the reason (utf-8, length-prefixed) and the rejected counts as
              (key, count) pairs, length-prefixed.

The sending side of the control thread (pack_request, unpack_result) is a few `struct` calls, `tobytes` and
slicing: no pickle and almost no numpy on the loop thread. A record that does not decode raises WireError
(a ValueError) whose one-line message names what is wrong.
"""
from __future__ import annotations

import pickle
import struct
from dataclasses import dataclass

import numpy as np

from amrd.control.selection import Prediction

VERSION = 1
REQUEST_MAGIC = b"AMSQ"
TRAJECTORY_MAGIC = b"AMST"
RESULT_MAGIC = b"AMSR"
KINDS = {REQUEST_MAGIC: "request", TRAJECTORY_MAGIC: "trajectory", RESULT_MAGIC: "result"}

REQUEST_HEAD = struct.Struct("<4sBqHHBd")  # magic, version, seq, n, k, radius present, t_k
RESULT_HEAD = struct.Struct("<4sBqiBdHIH")  # magic, version, seq, index, fallback, elapsed_ms, n, reason, rejected
REJECTED_KEY = struct.Struct("<B")  # the length of one rejected key (utf-8)
REJECTED_COUNT = struct.Struct("<q")
MAX_AXES = 0xFFFF
F64 = np.dtype("<f8")  # the arrays' values on the wire (the host's own float64 on a little-endian host)
BOOL = np.dtype(bool)  # built once: a dtype given as an object skips numpy's conversion of `bool`


class WireError(ValueError):
    """A record of the selection worker's pipe that cannot be built or decoded (one line: what is wrong)."""


@dataclass
class SelResult:
    """The worker's answer for the switching time t_seq (amrd.runtime.selector)."""

    seq: int
    index: int
    lifted: np.ndarray
    fallback: bool
    reason: str
    elapsed_ms: float
    rejected: dict


def record_kind(buf: bytes) -> str:
    """'request', 'trajectory' or 'result' from the record's magic; WireError for anything else."""
    kind = KINDS.get(bytes(buf[:4]))
    if kind is None:
        raise WireError(f"selection record: bad magic {bytes(buf[:4])!r} (expected one of "
                        f"{', '.join(repr(m) for m in KINDS)})")
    return kind


def _check_head(buf: bytes, magic: bytes, size: int) -> None:
    """The record is at least `size` bytes and starts with `magic` and this VERSION."""
    what = KINDS[magic]
    if len(buf) < 5:
        raise WireError(f"selection {what} record: short record of {len(buf)} bytes, the header alone is {size}")
    if bytes(buf[:4]) != magic:
        raise WireError(f"selection {what} record: bad magic {bytes(buf[:4])!r}, expected {magic!r}")
    if buf[4] != VERSION:
        raise WireError(f"selection {what} record: version {buf[4]}, this side speaks {VERSION}")
    if len(buf) < size:
        raise WireError(f"selection {what} record: short record of {len(buf)} bytes, the header alone is {size}")


def _float_bytes(a, size: int, what: str) -> bytes:
    """`a` as `size` little-endian float64 values (no conversion when it is one already)."""
    if type(a) is not np.ndarray or a.dtype is not F64:
        a = np.asarray(a, dtype=F64)
    if a.size != size:
        raise WireError(f"selection request: {what} has {a.size} values, expected {size}")
    return a.tobytes()


def pack_request(seq: int, pred: Prediction, current) -> bytes:
    """The request for t_seq: header, w, phi, obstacles, obstacle_vel, obstacle_radius (if any), current."""
    phi, obs, rad = pred.phi, pred.obstacles, pred.obstacle_radius
    n = phi.size if type(phi) is np.ndarray else len(phi)
    k2 = obs.size if type(obs) is np.ndarray else np.asarray(obs).size
    k = k2 // 2
    if k2 != 2 * k or k > MAX_AXES or n > MAX_AXES:
        raise WireError(f"selection request: {k2} obstacle coordinates and {n} joints (expected (k, 2) and "
                        f"at most {MAX_AXES})")
    if type(current) is not np.ndarray or current.dtype.char != "?" or current.size != n:
        raise WireError(f"selection request: current must be {n} bools, got {np.asarray(current).dtype} "
                        f"of {np.asarray(current).size}")
    try:
        head = REQUEST_HEAD.pack(REQUEST_MAGIC, VERSION, seq, n, k, rad is not None, pred.t_k)
    except struct.error as e:
        raise WireError(f"selection request: seq {seq!r} or t_k {pred.t_k!r} does not fit ({e})") from None
    parts = [head, _float_bytes(pred.w, 3, "w"), _float_bytes(phi, n, "phi"), _float_bytes(obs, k2, "obstacles"),
             _float_bytes(pred.obstacle_vel, k2, "obstacle_vel")]
    if rad is not None:
        parts.append(_float_bytes(rad, k, "obstacle_radius"))
    parts.append(current.tobytes())
    return b"".join(parts)


def unpack_request(buf: bytes, trajectory) -> tuple[int, Prediction, np.ndarray]:
    """(seq, Prediction with `trajectory`, current) from a request record (the worker's side)."""
    buf = bytes(buf)
    _check_head(buf, REQUEST_MAGIC, REQUEST_HEAD.size)
    _, _, seq, n, k, has_radius, t_k = REQUEST_HEAD.unpack_from(buf)
    if has_radius not in (0, 1):
        raise WireError(f"selection request record: radius flag {has_radius}, expected 0 or 1")
    floats = 3 + n + 4 * k + (k if has_radius else 0)
    want = REQUEST_HEAD.size + 8 * floats + n
    if len(buf) != want:
        raise WireError(f"selection request record: {len(buf)} bytes, expected {want} for n = {n}, "
                        f"{k} obstacles{' with radii' if has_radius else ''}")
    a = np.frombuffer(buf, dtype="<f8", count=floats, offset=REQUEST_HEAD.size).astype(float)
    cuts = np.cumsum([3, n, 2 * k, 2 * k])
    w, phi, obs, vel, rad = np.split(a, cuts)
    cur = buf[want - n:]
    if cur.translate(None, b"\x00\x01"):
        raise WireError("selection request record: current holds bytes other than 0 and 1")
    pred = Prediction(t_k, w, phi, trajectory, obs.reshape(k, 2), vel.reshape(k, 2), rad if has_radius else None)
    return seq, pred, np.frombuffer(cur, dtype=bool).copy()


def pack_trajectory(trajectory) -> bytes:
    """The trajectory record: the object pickled (it is sent only when it changes)."""
    try:
        body = pickle.dumps(trajectory, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as e:  # a trajectory that does not pickle: the request cannot be sent
        raise WireError(f"selection trajectory: does not pickle ({type(e).__name__}: {str(e)[:80]})") from None
    return TRAJECTORY_MAGIC + bytes((VERSION,)) + body


def unpack_trajectory(buf: bytes):
    """The trajectory object of a trajectory record (the worker's side)."""
    buf = bytes(buf)
    _check_head(buf, TRAJECTORY_MAGIC, 6)
    try:
        return pickle.loads(bytes(buf[5:]))
    except Exception as e:
        raise WireError(f"selection trajectory record: does not unpickle ({type(e).__name__}: "
                        f"{str(e)[:80]})") from None


def pack_result(r: SelResult) -> bytes:
    """The result record (the worker's side)."""
    lifted = np.asarray(r.lifted, dtype=bool)
    reason = str(r.reason).encode("utf-8", "replace")
    parts = [b"", lifted.tobytes(), reason]
    for key, count in r.rejected.items():
        kb = str(key).encode("utf-8", "replace")
        if len(kb) > 0xFF:
            raise WireError(f"selection result: rejected key {str(key)[:40]!r}... longer than 255 bytes")
        parts += [REJECTED_KEY.pack(len(kb)), kb, REJECTED_COUNT.pack(int(count))]
    try:
        parts[0] = RESULT_HEAD.pack(RESULT_MAGIC, VERSION, int(r.seq), int(r.index), bool(r.fallback),
                                    float(r.elapsed_ms), lifted.size, len(reason), len(r.rejected))
    except struct.error as e:
        raise WireError(f"selection result: a field does not fit its record ({e})") from None
    return b"".join(parts)


def unpack_result(buf: bytes, n: int) -> SelResult:
    """The SelResult of a result record for a robot of n axes (the control thread's side: struct and
    slicing, no pickle; `lifted` is a read-only view of the record's bytes)."""
    if type(buf) is not bytes:
        buf = bytes(buf)
    size = len(buf)
    if size < RESULT_HEAD.size or buf[:4] != RESULT_MAGIC or buf[4] != VERSION:
        _check_head(buf, RESULT_MAGIC, RESULT_HEAD.size)  # raises, naming what is wrong
    _, _, seq, index, fallback, elapsed_ms, m, n_reason, n_rejected = RESULT_HEAD.unpack_from(buf)
    if m != n:
        raise WireError(f"selection result record: lifted of {m} axes, expected {n}")
    if fallback > 1:
        raise WireError(f"selection result record: fallback byte {fallback}, expected 0 or 1")
    at = RESULT_HEAD.size + m + n_reason
    if size < at:
        raise WireError(f"selection result record: {size} bytes, short of the {at} its lifted axes and reason need")
    lifted = buf[RESULT_HEAD.size:RESULT_HEAD.size + m]
    if lifted.translate(None, b"\x00\x01"):
        raise WireError("selection result record: lifted holds bytes other than 0 and 1")
    reason = _text(buf[at - n_reason:at], "reason")
    rejected, at = _rejected(buf, at, n_rejected)
    if size != at:
        raise WireError(f"selection result record: {size} bytes, {size - at} more than its fields")
    return SelResult(seq, index, np.frombuffer(lifted, dtype=BOOL), bool(fallback), reason, elapsed_ms, rejected)


def _rejected(buf: bytes, at: int, count: int) -> tuple[dict, int]:
    """The `count` (key, count) pairs of a result record from byte `at`: ({key: count}, the byte after)."""
    size, rejected, unpack = len(buf), {}, REJECTED_COUNT.unpack_from
    for _ in range(count):
        end = at + 1 + (buf[at] if at < size else 0) + 8
        if end > size:
            raise WireError(f"selection result record: {size} bytes, short of its {count} rejected counts")
        rejected[_text(buf[at + 1:end - 8], "rejected key")] = unpack(buf, end - 8)[0]
        at = end
    return rejected, at


def _text(b: bytes, what: str) -> str:
    """`b` decoded as utf-8; WireError naming `what` when it is not."""
    try:
        return b.decode("utf-8")
    except UnicodeDecodeError as e:
        raise WireError(f"selection result record: {what} is not utf-8 ({e.reason} at byte {e.start})") from None
