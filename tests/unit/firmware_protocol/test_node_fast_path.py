"""The reference node's fast paths against the general ones they shortcut: protocol 2's tick frames (SyncCommand,
CommandHigh) decoded in `handle` without NodeFrames' dispatch, and the usual Feedback readings packed without a
`_sensor` call each. A node given each payload as bytes (the fast path) and its twin given it as a bytearray (the
general path) answer the same frames and end in the same state, over random frames and readings."""
import math
import random

import numpy as np

import firmware_protocol as fp
from firmware_protocol import codec_fd as fd

SP = fp.Setpoint


def _state(node) -> dict:
    """What the node holds, its decoders left out (functions: the twins' are distinct objects)."""
    out = {k: v for k, v in vars(node).items() if not callable(v) and k not in ("_frames", "_p", "stats")}
    out["_pending"] = None if node._pending is None else vars_of(node._pending)
    out["_active"] = None if node._active is None else vars_of(node._active)
    out["stats"] = {k: (list(v) if k == "transitions" else v) for k, v in vars(node.stats).items()}
    return out


def vars_of(sp) -> tuple:
    return tuple(getattr(sp, k) for k in sp.__slots__)


def _setpoint(rng) -> SP:
    """A set-point; its wheels turning now and then (rejected by a node without them)."""
    return SP(rng.uniform(-1.0, 1.0), (rng.choice((0.0, rng.uniform(-5.0, 5.0))), rng.choice((0.0, 0.0, 1.5))),
              rng.random() < 0.3, rng.random() < 0.9)


def _frames(rng, tick: int):
    """One tick's frames, and now and then a frame of another kind or a malformed one."""
    sps = tuple(_setpoint(rng) for _ in range(8))
    out = [fd.encode(fp.CommandHigh(tick & 0xFF, sps)), fd.encode(fp.SyncCommand(tick & 0xFFFF, sps))]
    r = rng.random()
    if r < 0.05:
        out.append((fd.SYNC_ID, bytes(rng.randrange(0, 64))))  # a wrong length
    elif r < 0.08:
        out.append((fd.COMMAND_HIGH_ID, bytes(rng.randrange(0, 64))))
    elif r < 0.1:
        out.append(fd.encode(fp.EStop(rng.random() < 0.5)))
    elif r < 0.13:
        out.append(fd.encode(fp.Reset(0)))
    return out


def test_tick_frames_decoded_in_handle_as_the_general_dispatch_decodes_them():
    rng = random.Random(7)
    accepted = rejected = 0
    for nid, wheels in ((1, 1), (8, 2), (9, 0), (16, 1)):
        fast = fp.NodeStateMachine(nid, wheels, protocol=2)
        general = fp.NodeStateMachine(nid, wheels, protocol=2)
        tick = 0
        for k in range(400):
            tick += 1 if rng.random() < 0.95 else rng.choice((0, 2, 5))  # repeats and gaps too
            for arb, data in _frames(rng, tick):
                now = 0.001 * k
                assert fast.handle(arb, data, now) == general.handle(arb, bytearray(data), now)
            assert _state(fast) == _state(general), (nid, k)
        accepted, rejected = accepted + fast.stats.accepted, rejected + fast.stats.rejected
    assert accepted > 400 and rejected > 50  # set-points kept and refused alike


def test_protocol_1_frames_and_other_ids_take_the_general_path_alike():
    rng = random.Random(3)
    fast, general = fp.NodeStateMachine(3, 2, protocol=1), fp.NodeStateMachine(3, 2, protocol=1)
    for k in range(200):
        frames = [fp.encode(fp.Command(3, rng.uniform(-1, 1), (1.0, -1.0), False, True, k & 0xFF)),
                  fp.encode(fp.Sync(k & 0xFFFF)), (fd.SYNC_ID, bytes(rng.randrange(0, 9)))]
        for arb, data in frames:
            assert fast.handle(arb, data, 0.01 * k) == general.handle(arb, bytearray(data), 0.01 * k)
    assert _state(fast) == _state(general) and fast.state is fp.NodeState.OPERATIONAL


def _reading(rng, lo: float, hi: float) -> float:
    r = rng.random()
    if r < 0.03:
        return rng.choice((math.nan, math.inf, -math.inf))
    if r < 0.08:
        return rng.choice((lo, hi)) * rng.uniform(1.0, 3.0)  # out of range: saturated (a yaw: an encoder fault)
    return rng.uniform(lo, hi)


def test_usual_feedback_readings_pack_as_the_sensor_checks_pack_them():
    """Python floats take the fast path; the same values as numpy floats (not `float` by type) take `_sensor`."""
    rng = random.Random(11)
    for proto in (1, 2):
        for nid, wheels in ((2, 0), (4, 1), (7, 2)):
            fast, general = fp.NodeStateMachine(nid, wheels, protocol=proto), fp.NodeStateMachine(nid, wheels, protocol=proto)
            for node in (fast, general):
                node.handle(*(fp.encode(fp.Sync(0)) if proto == 1 else fd.encode_tick(0, {})[-1]), now=0.0)
            for k in range(300):
                v = [_reading(rng, -3.2, 3.2), _reading(rng, -6.0, 6.0), _reading(rng, -1e3, 1e3),
                     _reading(rng, -60.0, 60.0), _reading(rng, -1e3, 1e3), _reading(rng, -60.0, 60.0)]
                pitch = rng.choice(list(fp.PitchState))
                a = fast.feedback_frames(v[0], v[1], (v[2], v[4]), (v[3], v[5]), pitch)
                n = [np.float64(x) for x in v]
                b = general.feedback_frames(n[0], n[1], (n[2], n[4]), (n[3], n[5]), pitch)
                assert a == b, (proto, nid, k, v)
                assert _state(fast) == _state(general)
                if fast.state is fp.NodeState.FAULT:  # an encoder fault latched: clear it, go on
                    for node in (fast, general):
                        node.handle(*(fp.encode(fp.Reset(0)) if proto == 1 else fd.encode(fp.Reset(0))), now=0.0)
            assert fast.stats.state_changes > 2  # faults were latched and cleared on the way
