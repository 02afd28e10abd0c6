"""What the telemetry thread takes off the loop thread: with the thread running, the document goes to the
NetPort's `publish_state_now` (encoded and sent on that thread) where the port has one, and the path ahead
(event 'plan') is sampled there too; without the thread (lock-step, direct tick() calls) both happen at once
on the caller's thread, through `publish_state`."""
import collections
import threading
import time

import pytest

from amrd.runtime import publisher as pub_mod
from amrd.runtime.publisher import TelemetryPublisher


class Net:
    def __init__(self, now_too: bool):
        self.queued, self.now = [], []
        if now_too:
            self.publish_state_now = lambda doc: self.now.append((doc["seq"], threading.current_thread().name))

    def publish_state(self, doc):
        self.queued.append((doc["seq"], threading.current_thread().name))


def _publisher(monkeypatch, net):
    monkeypatch.setattr(pub_mod.tm, "ring_stats", lambda snap: {})
    monkeypatch.setattr(pub_mod.tm, "telemetry_doc", lambda snap, now, seq, rings: {"seq": seq, "timing": {}})
    return TelemetryPublisher(net, collections.Counter(), split=None)


def _wait(pred, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not pred():
        time.sleep(0.005)
    return pred()


def test_threaded_documents_go_out_on_the_telemetry_thread_without_a_second_hop(monkeypatch):
    for now_too in (True, False):
        net = Net(now_too)
        p = _publisher(monkeypatch, net)
        p.start()
        try:
            p.hand("snap", 0.0)
            assert _wait(lambda: net.now or net.queued)
        finally:
            p.stop()
        if now_too:
            assert net.now == [(1, "amrd-telemetry")] and net.queued == []
        else:  # a port without it: its publish_state, still from the telemetry thread
            assert net.queued == [(1, "amrd-telemetry")]


def test_unthreaded_documents_go_through_publish_state_on_the_callers_thread(monkeypatch):
    net = Net(now_too=True)
    p = _publisher(monkeypatch, net)
    p.hand("snap", 0.0)
    assert net.queued == [(1, threading.current_thread().name)] and net.now == []


class _Line:
    duration = None

    def __call__(self, t):
        return [0.1 * t, 0.0, 0.0], None


def test_the_plan_is_sampled_on_the_telemetry_thread_and_at_once_without_it():
    got = []

    def emit(detail, error):
        got.append((threading.current_thread().name, detail, error))

    p = TelemetryPublisher(Net(False), collections.Counter(), split=None)
    p.hand_plan(_Line(), 2.0, emit)  # not threaded: at once, here
    assert got[0][0] == threading.current_thread().name and got[0][1]["t_ctrl"] == 2.0 and got[0][2] is None
    p.start()
    try:
        p.hand_plan(_Line(), 3.0, emit)
        assert _wait(lambda: len(got) == 2)
    finally:
        p.stop()
    name, detail, error = got[1]
    assert name == "amrd-telemetry" and error is None
    assert detail["t_ctrl"] == 3.0 and detail["points"][0] == pytest.approx([3.0, 0.3, 0.0])


def test_a_plan_that_raises_is_one_error_never_the_callers(monkeypatch):
    got = []

    def broken(t):
        raise ValueError("bad path")

    c = collections.Counter()
    p = TelemetryPublisher(Net(False), c, split=None)
    p.hand_plan(broken, 0.0, lambda detail, error: got.append((detail, error)))
    assert got == [(None, "plan: ValueError: bad path")] and c["plan_errors"] == 1


def test_wake_is_a_binary_semaphore_across_threads():
    import threading
    import time

    from amrd.runtime.publisher import Wake

    w = Wake()
    assert w.wait(0.01) is False  # nothing set: the wait times out
    w.set()
    w.set()  # two before a wait count as one
    assert w.wait(0.01) is True and w.wait(0.01) is False
    got = []
    t = threading.Thread(target=lambda: got.append(w.wait(2.0)))
    t.start()
    time.sleep(0.05)
    t0 = time.monotonic()
    w.set()  # from this thread: wakes the waiter at once
    t.join(2.0)
    assert got == [True] and time.monotonic() - t0 < 1.0
