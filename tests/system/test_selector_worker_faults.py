"""The selection worker may die mid-run: killed (SIGKILL), stopped (SIGSTOP) or answering garbage. The
selector answers what is pending with the grounded result (mode 0, fallback), restarts the worker after a
back-off and counts it; the daemon keeps RUNNING on the current mode, grounds at the next switching time
through the smooth switch and writes one journal line. Every wait is bounded in time."""
from __future__ import annotations

import os
import pickle
import signal
import socket
import struct
import subprocess
import time
from multiprocessing.connection import Connection

import numpy as np
import pytest

from amrd.control.selection import Prediction
from amrd.control.trajectory import paper_trajectory
from amrd.model.modes import mode_table
from amrd.runtime import selector as selmod
from amrd.runtime import selwire
from amrd.runtime.selector import SelResult, Selector
from amrd.testing.lockstep import LockStep, events_within, standin_build as make_build



def pred(b):
    """The prediction of tests/unit/amrd/test_runtime_selector.py: the paper's start, one obstacle."""
    return Prediction(1.0, np.array([0.01, 0.0, np.pi]), np.zeros(b.n), paper_trajectory(),
                      np.array([[-0.3, -0.09]]), np.array([[0.0, 0.01]]))


RESTART_WITHIN_S = 90.0  # back-off 1 s + a fresh interpreter's imports on a loaded 2-core host


def started(b):
    s = Selector(b, mode_table(b), b.controller, "process")
    s.start()
    assert s.worker == "process" and s.worker_pid is not None
    return s


def wait_restarted(s, b, seq0: int) -> int:
    """Submit/take (as the daemon does each period) until the worker is back; -> the next free seq."""
    seq, end = seq0, time.monotonic() + RESTART_WITHIN_S
    while s.restarts == 0 and time.monotonic() < end:
        s.submit(seq, pred(b), np.zeros(b.n, dtype=bool))
        s.take(seq)
        seq += 1
        time.sleep(0.1)
    assert s.restarts == 1 and s.worker_state == "up", s.take_events()
    return seq


def assert_grounded(r, why: str):
    assert r is not None and r.index == 0 and r.fallback and not r.lifted.any() and why in r.reason, r


def assert_serves(s, b, seq: int):
    ref = Selector(b, mode_table(b), b.controller, "inline")
    ref.submit(seq, pred(b), np.zeros(b.n, dtype=bool))
    s.submit(seq, pred(b), np.zeros(b.n, dtype=bool))
    r, e = s.take(seq, wait=30.0), ref.take(seq)
    assert r is not None and (r.index, r.fallback) == (e.index, e.fallback) and "lost" not in r.reason
    assert "before any trajectory" not in r.reason  # the new worker was sent the trajectory first


def served_once(s, b):
    """The worker answers a first request (it is up and has the trajectory)."""
    s.submit(1, pred(b), np.zeros(b.n, dtype=bool))
    assert s.take(1, wait=30.0) is not None


def test_worker_sigkilled_pending_request_grounded_then_restarted():
    b = make_build()
    s = started(b)
    try:
        served_once(s, b)
        pid = s.worker_pid
        os.kill(pid, signal.SIGSTOP)  # it cannot answer request 2 before the kill (this test preempted between)
        s.submit(2, pred(b), np.zeros(b.n, dtype=bool))
        os.kill(pid, signal.SIGKILL)  # a stopped process too
        r = s.take(2, wait=5.0)
        assert_grounded(r, "lost")
        assert s.lost == 1 and s.worker_state == "down" and s.worker == "process"  # not degraded to inline
        (msg, detail), = events_within(s)
        assert "lost" in msg and "signal 9" in msg and "grounded" in msg and detail["pending"] == [2]
        s.submit(3, pred(b), np.zeros(b.n, dtype=bool))  # while down: answered at once, grounded
        assert_grounded(s.take(3), "not running")
        seq = wait_restarted(s, b, 4)
        assert s.worker_pid not in (None, pid)
        assert_serves(s, b, seq)
    finally:
        s.close()


def test_worker_sigstopped_is_declared_lost_after_two_periods_and_killed():
    b = make_build()
    s = started(b)
    pid = s.worker_pid
    try:
        os.kill(pid, signal.SIGSTOP)
        s.submit(1, pred(b), np.zeros(b.n, dtype=bool))
        assert s.take(1) is None  # late at t_1: the daemon keeps the current mode
        s.submit(2, pred(b), np.zeros(b.n, dtype=bool))
        end = time.monotonic() + selmod.STALL_PERIODS * b.dT + 5.0
        while s.lost == 0 and time.monotonic() < end:
            time.sleep(0.05)
            s.peek(2)
        assert s.lost == 1
        assert_grounded(s.take(2), "no answer")
        (msg, _), = events_within(s)
        assert "stopped or hung" in msg
        with pytest.raises(ProcessLookupError):  # killed (a stopped process too) and reaped
            for _ in range(50):
                os.kill(pid, 0)
                time.sleep(0.1)
        seq = wait_restarted(s, b, 3)
        assert_serves(s, b, seq)
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
        s.close()


def fake_worker(s):
    """Replace the selector's worker by a socket this test writes to; -> our end."""
    s._kill_proc()
    a, b_ = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    s._conn = Connection(a.detach())
    return Connection(b_.detach())


def garbage_record(garbage: str, b) -> bytes:
    """What the fake worker answers request 1 with."""
    out_of_table = selwire.pack_result(SelResult(1, 999, np.zeros(b.n, dtype=bool), False, "", 1.0, {}))
    return {"mode outside the table": out_of_table,
            "not a result": pickle.dumps({"seq": 1, "index": 3}),
            "a short record": out_of_table[:-1],
            "bytes of no record": b"\x80\x05junk that is no record"}[garbage]


@pytest.mark.parametrize("garbage, line", [("mode outside the table", "mode 999 outside the table"),
                                           ("not a result", "bad magic"),
                                           ("a short record", "short of the"),
                                           ("bytes of no record", "bad magic")])
def test_worker_answering_garbage_is_lost_and_its_request_grounded(garbage, line):
    b = make_build()
    s = started(b)
    try:
        peer = fake_worker(s)
        s.submit(1, pred(b), np.zeros(b.n, dtype=bool))
        assert peer.poll(5) and selwire.record_kind(peer.recv_bytes()) == "trajectory"  # a new connection
        assert peer.poll(5) and selwire.unpack_request(peer.recv_bytes(), None)[0] == 1
        peer.send_bytes(garbage_record(garbage, b))
        r = s.take(1, wait=5.0)
        assert_grounded(r, "garbage")
        assert s.lost == 1
        (msg, _), = events_within(s)
        assert "garbage from the worker" in msg and line in msg and "\n" not in msg
        peer.close()
        seq = wait_restarted(s, b, 2)
        assert_serves(s, b, seq)
    finally:
        s.close()


def test_a_request_the_worker_cannot_decode_ends_it_and_it_is_lost_then_restarted():
    b = make_build()
    s = started(b)
    try:
        served_once(s, b)
        proc = s._proc
        s._conn.send_bytes(selwire.pack_request(2, pred(b), np.zeros(b.n, dtype=bool))[:-1])  # one byte short
        s._pending[2] = time.monotonic()
        assert proc.wait(timeout=30.0) == 1  # the worker ends by itself (nothing else touched it yet)
        r = s.take(2, wait=10.0)
        assert_grounded(r, "lost")
        (msg, _), = events_within(s)
        assert "the process ended (exit 1)" in msg
        seq = wait_restarted(s, b, 3)
        assert_serves(s, b, seq)
    finally:
        s.close()


# ------------------------------------------------------------------- the loss off the control thread
SLOW_WAIT_S = 1.0  # every wait on the stand-in worker first sleeps this long (a process slow to reap)


def sleeping_worker(s, slow_wait_s: float = 0.0):
    """In the selector's worker's place: a `sleep` process holding the other end of the pipe (its end closes
    the pipe, as the worker's does), answering nothing; each wait on its Popen first sleeps `slow_wait_s`.
    -> the Popen."""
    s._kill_proc()
    a, c = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    proc = subprocess.Popen(["sleep", "30"], pass_fds=(c.fileno(),), stdin=subprocess.DEVNULL)
    c.close()
    s._proc, s._conn = proc, Connection(a.detach())
    real_wait = proc.wait

    def slow_wait(timeout=None):
        time.sleep(slow_wait_s)
        return real_wait(timeout=timeout)

    proc.wait = slow_wait
    return proc


def ended_unreaped(pid: int, timeout: float = 10.0) -> bool:
    """The process has ended (a zombie, left to be reaped by its Popen) within `timeout` seconds."""
    end = time.monotonic() + timeout
    for _ in range(int(timeout / 0.005) + 1):
        if os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None:
            return True
        if time.monotonic() >= end:
            break
        time.sleep(0.005)
    return False


@pytest.mark.parametrize("fault, why", [("pipe end", "the process ended (signal 9)"),
                                        ("no answer", "(stopped or hung)")])
def test_a_loss_does_not_wait_for_the_process_and_its_reaper_words_the_line(fault, why):
    b = make_build()
    s = Selector(b, mode_table(b), b.controller, "process")  # not started: the stand-in worker is set by hand
    try:
        proc = sleeping_worker(s, SLOW_WAIT_S)
        if fault == "pipe end":
            s._pending[2] = time.monotonic()
            os.kill(proc.pid, signal.SIGKILL)
            assert ended_unreaped(proc.pid)  # its end of the pipe is closed: the next peek reads the EOF
        else:
            s._pending[2] = time.monotonic() - selmod.STALL_PERIODS * b.dT - 1.0  # unanswered too long
        t0 = time.monotonic()
        r = s.peek(2)  # finds the loss, on this (the control) thread
        line_at_once = s.has_events()
        took = time.monotonic() - t0
        assert took < 0.5 * SLOW_WAIT_S, f"the loss waited {took:.2f} s for the process"
        assert_grounded(r, "lost")
        assert s.lost == 1 and s.worker_state == "down" and s.worker_pid is None and not s._pending
        assert not line_at_once  # the reaper is still waiting for the process
        (msg, detail), = events_within(s)
        assert f"selection worker (pid {proc.pid}) lost: " in msg and why in msg and "all grounded at t_2" in msg
        assert detail == {"why": detail["why"], "pid": proc.pid, "lost": 1,
                          "restart_in_s": selmod.RESTART_BACKOFF_S, "pending": [2]}
        assert why in detail["why"]
        assert proc.returncode == -signal.SIGKILL  # reaped: no zombie left
        with pytest.raises(ProcessLookupError):
            os.kill(proc.pid, 0)
        reaper = s._reaper
        assert reaper.name == "amrd-selector-reaper" and reaper.is_alive() and s._reap_q.empty()  # idle
    finally:
        s.close()
    assert not reaper.is_alive()  # ended by close()


def test_close_right_after_a_loss_joins_its_reaper_and_leaves_no_zombie():
    b = make_build()
    s = Selector(b, mode_table(b), b.controller, "process")
    try:
        proc = sleeping_worker(s, SLOW_WAIT_S)
        s._pending[1] = time.monotonic() - selmod.STALL_PERIODS * b.dT - 1.0
        s.peek(1)
        assert s.lost == 1 and not s.has_events()  # lost; the reaper is still waiting for the process
        reaper = s._reaper
        assert s.helper_threads() == [("amrd-selector-reaper", reaper.native_id)]  # for the daemon's placement
    finally:
        s.close()
    assert reaper.name == "amrd-selector-reaper" and not reaper.is_alive()  # joined, after its process
    assert s.helper_threads() == []
    assert proc.returncode == -signal.SIGKILL  # reaped: no zombie
    (msg, _), = s.take_events()  # the reaper's line, appended before close() returned
    assert f"(pid {proc.pid}) lost: no answer" in msg


# ---------------------------------------------------------------------------------- the daemon
def test_daemon_places_the_reaper_among_its_helpers():
    """The reaper takes the interpreter lock when it reports a loss: the daemon gives it the helpers' CPUs
    (realtime.helper_cpus 'loop': the loop's CPU, where it runs only while the loop sleeps)."""
    import can

    from amrd.io.links import make_daemon
    from amrd.runtime.clock import MonotonicClock
    from amrd.runtime.ports import NullNet
    from amrd.testing.inprocess import run_daemon_ticks

    cpus = sorted(os.sched_getaffinity(0))
    b = make_build(worker="process", realtime={"cpu_affinity": [cpus[0]], "helper_cpus": "loop"})
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    d = make_daemon(b, clock=MonotonicClock(), can_bus=bus, net_port=NullNet())
    assert run_daemon_ticks(d, bus, 10, timeout_s=60.0)
    rep = [r for r in d.realtime_report if r["knob"] == "helper_cpus" and r.get("thread") == "amrd-selector-reaper"]
    assert len(rep) == 1 and rep[0]["applied"], rep


def lifted_run(h):
    """Paper trajectory past an obstacle: the selection lifts axes."""
    h.step(3)
    h.cmd("trajectory", {"type": "paper"})
    assert h.apply("start")["ok"]


def obstacle(h, i):
    h.net.put_obstacles({"seq": i, "stamp": 0.0, "obstacles": [
        {"id": "o", "p": [-0.3, 0.01 * (h.clock.now() - h.d.t_start) - 0.1], "vel": None}]})


@pytest.mark.parametrize("fault", ["SIGKILL", "SIGSTOP"])
def test_daemon_keeps_running_grounds_at_the_next_switch_and_restarts_the_worker(fault):
    b = make_build(worker="process", realtime={"selection_wait": False})
    h = LockStep(b)
    pid = None
    try:
        lifted_run(h)
        dT, i = b.dT, 0
        while h.d.mode == 0 and h.clock.now() - h.d.t_start < 20.0:  # until a lifted mode runs
            obstacle(h, i := i + 1)
            h.step()
        assert h.d.mode != 0, "no lifted mode selected: the scenario does not exercise the switch"
        mode_before, pid = h.d.mode, h.d.selector.worker_pid
        os.kill(pid, getattr(signal, fault))
        t_kill = h.clock.now() - h.d.t_start
        modes, states, end = [], [], time.monotonic() + RESTART_WITHIN_S
        while h.d.selector.restarts == 0 and time.monotonic() < end:
            obstacle(h, i := i + 1)
            h.step()
            modes.append((h.clock.now() - h.d.t_start, h.d.mode))
            states.append(h.d.state)
            if fault == "SIGSTOP" and h.d.selector.lost == 0:
                time.sleep(0.002)  # lock-step runs faster than the wall clock the stall is judged on
        for _ in range(500):  # the loss's line comes from the reaper thread: a few more ticks at most
            if h.kinds("selection_worker"):
                break
            h.step()
            time.sleep(0.01)
        assert set(states) == {"RUNNING"}  # never stopped for it
        assert h.d.selector.restarts == 1 and h.d.counters["selection_worker_lost"] == 1
        first_switch = int(np.floor(t_kill / dT) + 1) * dT
        before = [m for t, m in modes if t < first_switch - 1e-9]
        assert all(m == mode_before for m in before)  # the current mode runs to the next switching time
        assert any(m == 0 for _, m in modes)  # then grounded
        lines = [e for e in h.d.events if e["kind"] == "selection_worker"]
        assert len(lines) == 1 and "lost" in lines[0]["msg"] and "grounded" in lines[0]["msg"]
        assert h.d.counters.get("guard_stability", 0) == 0 and h.d.margin > 0.0  # never tipped
        assert h.d.status()["selection"]["worker_restarts"] == 1
    finally:
        if pid is not None:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        h.close()
