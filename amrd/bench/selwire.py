"""`selection_wire_us`: the control thread's CPU (time.thread_time_ns) for the selection worker's two messages,
the way the selector spoke before (multiprocessing's pickling Connection.send / recv) and the way it speaks now
(amrd.runtime.selwire's records through send_bytes / recv_bytes):

  send  the request for t_k: `Connection.send((seq, Prediction, current))` (ForkingPickler, the trajectory
        object inside) -> `send_bytes(pack_request(seq, pred, current))` (the trajectory goes on its own, once)
  recv  the result found on the pipe: `Connection.recv()` of a pickled SelResult -> `unpack_result(recv_bytes())`

and, for scale, `bytes_only`: the record's send_bytes / recv_bytes alone (the pipe's floor: no packing, no
decoding); each `warm` (back to back, after one untimed call) and `cold` (one call after time.sleep(0.01): what a 100 Hz
tick finds after the host evicted its caches). The pipe is a real socketpair wrapped in Connection; a reader
thread drains the request's other end (it stops on an empty record, joined with a timeout); the result is
written to the pipe before the sleep, untimed, as the worker writes it while the loop sleeps. The ways
alternate in blocks (ABBA), so each sees the same minutes of the host; medians, and after / before.

What it covers: the calls alone, on paper-n8's prediction (one obstacle, the paper's Line trajectory), in this
process on the current CPU: not the tick around them, not the worker's side. Bounded: about
2 x 3 x samples x 10 ms of sleep (12 s; quick 0.7 s).
"""
from __future__ import annotations

import socket
import statistics
import threading
import time
from multiprocessing.connection import Connection
from multiprocessing.reduction import ForkingPickler

import numpy as np

COLD_SLEEP_S = 0.01
WAYS = ("before", "after", "bytes_only")


def _fixtures():
    """(n, seq, prediction, current, result): what the daemon sends at t_k and what comes back (paper-n8)."""
    from amrd.build.config import load_build
    from amrd.control.selection import Prediction
    from amrd.control.trajectory import paper_trajectory
    from amrd.runtime.selwire import SelResult

    b = load_build("paper-n8")
    n, h = b.n, 0.2
    w, w_dot = np.array([0.05, 0.0, np.pi]), np.array([0.01, 0.0, 0.0])
    phi, u = 0.25 * np.sin(np.arange(n) * 0.9), 0.02 * np.cos(np.arange(n))
    obs, vel = np.array([[-0.3, -0.09]]), np.array([[0.0, 0.01]])
    pred = Prediction(5.0, w + h * w_dot, phi + h * u, paper_trajectory(), obs + vel * h, vel.copy(), None)
    current = np.zeros(n, dtype=bool)
    current[2:4] = True
    lifted = np.zeros(n, dtype=bool)
    lifted[4:6] = True
    res = SelResult(5, 17, lifted, False, "ok", 12.5, {"practicality": 40, "stability": 2, "singular": 0,
                                                       "joint_limit": 1})
    return n, 5, pred, current, res


def _drain(conn: Connection, got: list) -> None:
    """The worker's end of the request pipe: read records until the empty one (or the pipe's end)."""
    for _ in range(10**6):
        try:
            if not conn.recv_bytes():
                return
        except (EOFError, OSError):
            return
        got[0] += 1


def _ways(fx, req: Connection, res_ours: Connection, res_peer: Connection) -> dict:
    """(message, way) -> (untimed prep or None, the timed call)."""
    from amrd.runtime.selwire import pack_request, pack_result, unpack_result

    n, seq, pred, current, res = fx
    msg, req_record = (seq, pred, current), pack_request(seq, pred, current)
    res_pickled, res_record = bytes(ForkingPickler.dumps(res)), pack_result(res)
    return {
        ("send", "before"): (None, lambda: req.send(msg)),
        ("send", "after"): (None, lambda: req.send_bytes(pack_request(seq, pred, current))),
        ("recv", "before"): (lambda: res_peer.send_bytes(res_pickled), res_ours.recv),
        ("recv", "after"): (lambda: res_peer.send_bytes(res_record), lambda: unpack_result(res_ours.recv_bytes(), n)),
        ("send", "bytes_only"): (None, lambda: req.send_bytes(req_record)),
        ("recv", "bytes_only"): (lambda: res_peer.send_bytes(res_record), res_ours.recv_bytes),
    }


def _sample(prep, call, cold: bool) -> float:
    """One timed call [µs of this thread's CPU], after its prep and (cold) after the sleep."""
    tt = time.thread_time_ns
    if prep is not None:
        prep()
    if cold:
        time.sleep(COLD_SLEEP_S)
    c0 = tt()
    call()
    return (tt() - c0) / 1e3


def _run(ways: dict, blocks: int, block: int) -> dict:
    """{(message, way, warm|cold): [µs]}: the ways alternated in blocks, in ABBA order."""
    out = {(m, w, c): [] for (m, w) in ways for c in ("warm", "cold")}
    for r in range(blocks):
        order = WAYS if r % 2 == 0 else WAYS[::-1]
        for msg in ("send", "recv"):
            for way in order:
                prep, call = ways[(msg, way)]
                if prep is not None:  # one untimed call: the warm block starts warm
                    prep()
                call()
                out[(msg, way, "warm")] += [_sample(prep, call, False) for _ in range(block)]
                out[(msg, way, "cold")] += [_sample(prep, call, True) for _ in range(block)]
    return out


def bench_selwire(quick: bool) -> dict:
    """{"send" | "recv": {"warm" | "cold": {"before", "after", "bytes_only" [µs, medians], "ratio" (after /
    before)}}, "bytes" (the messages' sizes), "samples" (per way and condition)}."""
    from amrd.runtime.selwire import pack_request, pack_result, pack_trajectory

    blocks, block = (2, 6) if quick else (10, 20)
    fx = _fixtures()
    n, seq, pred, current, res = fx
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    c, d = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    req, worker_end = Connection(a.detach()), Connection(b.detach())
    res_ours, res_peer = Connection(c.detach()), Connection(d.detach())
    got = [0]
    reader = threading.Thread(target=_drain, args=(worker_end, got), name="amrd-bench-selwire", daemon=True)
    reader.start()
    try:
        samples = _run(_ways(fx, req, res_ours, res_peer), blocks, block)
    finally:
        req.send_bytes(b"")
        reader.join(timeout=5.0)
        for conn in (req, worker_end, res_ours, res_peer):
            conn.close()
    sent = len(WAYS) * blocks * (2 * block + 1)
    if reader.is_alive() or got[0] != sent:
        raise RuntimeError(f"selwire bench: the reader got {got[0]} of {sent} requests (alive: {reader.is_alive()})")
    out = {"bytes": {"request_pickled": len(ForkingPickler.dumps((seq, pred, current))),
                     "request_record": len(pack_request(seq, pred, current)),
                     "trajectory_record": len(pack_trajectory(pred.trajectory)),
                     "result_pickled": len(ForkingPickler.dumps(res)), "result_record": len(pack_result(res))},
           "samples": blocks * block}
    for msg in ("send", "recv"):
        out[msg] = {}
        for cond in ("warm", "cold"):
            before, after, floor = (statistics.median(samples[(msg, w, cond)]) for w in WAYS)
            out[msg][cond] = {"before": round(before, 2), "after": round(after, 2), "ratio": round(after / before, 3),
                              "bytes_only": round(floor, 2)}
    return out
