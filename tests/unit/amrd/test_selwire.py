"""The selection worker's records (amrd.runtime.selwire): round trips field by field, every truncation and a
bad magic / version refused with a WireError naming it, and the selector sending the trajectory only when it
changes and again on a new connection."""
import socket
import time
from multiprocessing.connection import Connection

import numpy as np
import pytest

from amrd.control.selection import Prediction
from amrd.control.trajectory import Line, paper_trajectory
from amrd.runtime import selwire
from amrd.runtime.selector import Selector
from amrd.runtime.selwire import SelResult, WireError
from amrd.testing.lockstep import events_within, standin_build


def prediction(n: int, k: int, radius: bool, rng) -> Prediction:
    return Prediction(float(rng.uniform(0, 100)), rng.normal(size=3), rng.normal(size=n), paper_trajectory(),
                      rng.normal(size=(k, 2)), rng.normal(size=(k, 2)), rng.uniform(0.01, 0.2, k) if radius else None)


def result(n: int, reason: str, rejected: dict, rng) -> SelResult:
    return SelResult(int(rng.integers(0, 2**40)), int(rng.integers(0, 500)), rng.random(n) < 0.5,
                     bool(rng.random() < 0.5), reason, float(rng.uniform(0, 50)), rejected)


@pytest.mark.parametrize("n", [8, 16])
@pytest.mark.parametrize("k", [0, 1, 3])
@pytest.mark.parametrize("radius", [False, True])
def test_request_round_trip_field_by_field(n, k, radius):
    rng = np.random.default_rng(n * 10 + k + radius)
    p, cur = prediction(n, k, radius, rng), rng.random(n) < 0.5
    traj = object()
    seq, q, cur2 = selwire.unpack_request(selwire.pack_request(12345, p, cur), traj)
    assert seq == 12345 and q.t_k == p.t_k and q.trajectory is traj
    for f in ("w", "phi", "obstacles", "obstacle_vel"):
        a, b = getattr(p, f), getattr(q, f)
        assert b.dtype == np.float64 and b.shape == a.shape and np.array_equal(a, b), f
    if radius:
        assert q.obstacle_radius.shape == (k,) and np.array_equal(q.obstacle_radius, p.obstacle_radius)
    else:
        assert q.obstacle_radius is None
    assert cur2.dtype == bool and np.array_equal(cur2, cur)


@pytest.mark.parametrize("n", [8, 16])
@pytest.mark.parametrize("reason, rejected", [("ok", {}),
                                              ("no admissible candidate: stability=3; all grounded — φ₁ été",
                                               {"practicality": 12, "stability": 3, "singular": 0, "joint_limit": -1,
                                                "é": 2**40})])
def test_result_round_trip_field_by_field(n, reason, rejected):
    rng = np.random.default_rng(n)
    r = result(n, reason, rejected, rng)
    out = selwire.unpack_result(selwire.pack_result(r), n)
    assert (out.seq, out.index, out.fallback, out.reason, out.elapsed_ms) == (r.seq, r.index, r.fallback, reason,
                                                                              r.elapsed_ms)
    assert out.rejected == rejected and list(out.rejected) == list(rejected)
    assert out.lifted.dtype == bool and np.array_equal(out.lifted, r.lifted)


def test_every_truncation_of_a_request_or_a_result_raises_wire_error():
    rng = np.random.default_rng(1)
    req = selwire.pack_request(7, prediction(8, 3, True, rng), np.zeros(8, bool))
    res = selwire.pack_result(result(8, "ok ü", {"practicality": 1, "stability": 2}, rng))
    for cut in range(len(req)):
        with pytest.raises(WireError):
            selwire.unpack_request(req[:cut], None)
    for cut in range(len(res)):
        with pytest.raises(WireError):
            selwire.unpack_result(res[:cut], 8)
    with pytest.raises(WireError, match="more than its fields"):
        selwire.unpack_result(res + b"\x00", 8)
    with pytest.raises(WireError, match="expected"):
        selwire.unpack_request(req + b"\x00", None)


def test_bad_magic_version_lengths_and_text_name_themselves():
    rng = np.random.default_rng(2)
    res = selwire.pack_result(result(8, "ok", {"stability": 1}, rng))
    req = selwire.pack_request(1, prediction(8, 1, False, rng), np.zeros(8, bool))
    for buf, n, what in [(b"JUNK" + res[4:], 8, "bad magic b'JUNK'"), (req, 8, "bad magic b'AMSQ'"),
                         (res[:4] + bytes((9,)) + res[5:], 8, "version 9"), (res, 16, "lifted of 8 axes, expected 16")]:
        with pytest.raises(WireError, match=what) as e:
            selwire.unpack_result(buf, n)
        assert "\n" not in str(e.value)
    with pytest.raises(WireError, match="selection request record: version 2, this side speaks 1"):
        selwire.unpack_request(req[:4] + b"\x02" + req[5:], None)
    traj = selwire.pack_trajectory(Line((0, 0, 0), 0.0, 0.1))
    assert selwire.unpack_trajectory(traj) == Line((0, 0, 0), 0.0, 0.1)
    for cut in range(len(traj)):
        with pytest.raises(WireError):
            selwire.unpack_trajectory(traj[:cut])
    bad_text = selwire.pack_result(result(8, "ab", {}, rng)).replace(b"ab", b"\xff\xfe")
    with pytest.raises(WireError, match="reason is not utf-8"):
        selwire.unpack_result(bad_text, 8)
    at = len(req) - 1
    with pytest.raises(WireError, match="current holds bytes other than 0 and 1"):
        selwire.unpack_request(req[:at] + b"\x07", None)
    with pytest.raises(WireError, match="bad magic"):
        selwire.record_kind(b"\x80\x05junk")
    assert [selwire.record_kind(b) for b in (req, res, selwire.pack_trajectory(Line((0, 0, 0), 0.0, 0.1)))] == [
        "request", "result", "trajectory"]


def test_a_prediction_that_cannot_be_packed_is_refused_before_sending():
    rng = np.random.default_rng(3)
    p = prediction(8, 2, False, rng)
    with pytest.raises(WireError, match="obstacle_vel has 2 values, expected 4"):
        selwire.pack_request(1, Prediction(p.t_k, p.w, p.phi, None, p.obstacles, p.obstacle_vel[:1]), np.zeros(8, bool))
    with pytest.raises(WireError, match="current must be 8 bools"):
        selwire.pack_request(1, p, np.zeros(7, bool))
    with pytest.raises(WireError, match="trajectory: does not pickle"):
        selwire.pack_trajectory(lambda t: t)
    q = Prediction(p.t_k, list(p.w), p.phi.astype(np.float32), None, p.obstacles, p.obstacle_vel)  # converted
    _, back, _ = selwire.unpack_request(selwire.pack_request(1, q, np.zeros(8, bool)), None)
    assert np.array_equal(back.w, p.w) and np.allclose(back.phi, p.phi, atol=1e-6)


class RecordingConnection:
    """A connection that records what the selector sends (send_bytes) and never has anything to read."""

    def __init__(self):
        self.sent = []

    def send_bytes(self, buf):
        self.sent.append(selwire.record_kind(buf))

    def fileno(self):
        return -1


def test_the_trajectory_goes_only_when_it_changes_and_again_on_a_new_connection():
    b = standin_build()
    s = Selector(b, None, b.controller, "process")  # not started: the connection is set by hand
    rng = np.random.default_rng(4)
    p = prediction(b.n, 1, False, rng)
    cur = np.zeros(b.n, bool)
    s._conn = first = RecordingConnection()
    for seq in (1, 2, 3):
        s.submit(seq, p, cur)
    other = Prediction(p.t_k, p.w, p.phi, Line((0, 0, 0), 0.0, 0.1), p.obstacles, p.obstacle_vel)
    s.submit(4, other, cur)
    s.submit(5, other, cur)
    assert first.sent == ["trajectory", "request", "request", "request", "trajectory", "request", "request"]
    s._conn = second = RecordingConnection()  # a new worker: it has no trajectory yet
    s.submit(6, other, cur)
    s.submit(7, other, cur)
    assert second.sent == ["trajectory", "request", "request"]
    assert sorted(s._pending) == [1, 2, 3, 4, 5, 6, 7]
    s._conn = None


def test_a_request_that_cannot_be_packed_is_answered_grounded_at_once():
    b = standin_build()
    s = Selector(b, None, b.controller, "process")
    s._conn = conn = RecordingConnection()
    p = prediction(b.n, 1, False, np.random.default_rng(5))
    s.submit(1, Prediction(p.t_k, p.w, p.phi, lambda t: t, p.obstacles, p.obstacle_vel), np.zeros(b.n, bool))
    r = s._results[1]
    assert r.index == 0 and r.fallback and "does not pickle" in r.reason and conn.sent == [] and not s._pending
    s._conn = None


def test_garbage_bytes_from_the_worker_lose_it_with_the_wire_errors_line():
    b = standin_build()
    s = Selector(b, None, b.controller, "process")
    a, c = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    s._conn, peer = Connection(a.detach()), Connection(c.detach())
    try:
        s._pending[1] = time.monotonic()  # a request the worker answers with garbage
        peer.send_bytes(b"\x80\x05junk that is no record")
        assert s.peek(1) is not None
        r = s.take(1)
        assert r.index == 0 and r.fallback and "lost (garbage from the worker" in r.reason
        (msg, _), = events_within(s)
        assert "garbage from the worker: selection result record: bad magic" in msg and s.lost == 1
    finally:
        peer.close()
        s._kill_proc()


def test_bench_selwire_measures_both_ways_of_both_messages(capsys):
    """`amrd bench`'s selection_wire_us: the request's send and the result's read, pickled Connection and selwire
    record, warm and cold, on a socketpair (every request reaches the reader, or it raises); its report line."""
    from amrd.bench.report import print_selwire
    from amrd.bench.selwire import bench_selwire

    res = bench_selwire(quick=True)
    assert set(res) == {"send", "recv", "bytes", "samples"} and res["samples"] == 12
    for msg in ("send", "recv"):
        assert set(res[msg]) == {"warm", "cold"}
        for r in res[msg].values():
            assert r["before"] > 0 and r["after"] > 0 and r["bytes_only"] > 0
            assert r["ratio"] == pytest.approx(r["after"] / r["before"], rel=0.01)
    by = res["bytes"]
    assert by["request_record"] == 26 + 8 * (3 + 8 + 4) + 8 < by["request_pickled"]  # paper-n8, one obstacle
    assert by["result_record"] < by["result_pickled"]
    print_selwire(res)
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and out[0].startswith("  selection_wire_us send warm") and "recv" in out[1]
