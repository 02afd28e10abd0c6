"""ZenohLink on loopback: latest-sample inputs, counted bad inputs, publishers, liveliness, and
queryables that always reply."""
import json
import threading
import time
from concurrent.futures import Future

import pytest

zenoh = pytest.importorskip("zenoh")

from amrd import payloads as pl
from amrd.io.zenoh.config import free_port, loopback
from amrd.io.zenoh.link import ZenohLink


def wait_for(pred, timeout=5.0):
    t = time.monotonic() + timeout
    while time.monotonic() < t:
        if pred():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def pair():
    port = free_port()
    pending = []

    def on_command(verb, body):
        if verb == "now":
            return pl.reply_ok({"body": body.decode()})
        if verb == "later":
            f = Future()
            pending.append(f)
            threading.Timer(0.05, lambda: f.set_result(pl.reply_ok({"applied": True}))).start()
            return f, pl.reply_ok({"accepted": True})
        if verb == "never":
            return Future(), pl.reply_ok({"accepted": True})
        if verb == "boom":
            raise RuntimeError("bug")
        return pl.reply_err(f"unknown verb {verb!r}")

    link = ZenohLink(loopback(port, listen=True), "r1", reply_timeout_s=0.3)
    link.open(on_command)
    s = zenoh.open(loopback(port, listen=False))
    yield link, s
    s.close()
    link.close()


def get(s, key, body=b"", timeout=3.0):
    out = []
    for r in s.get(key, payload=body, timeout=timeout):
        out.append(json.loads(r.ok.payload.to_bytes()) if r.ok else {"zenoh_err": r.err.payload.to_bytes()})
    return out


def test_latest_sample_only_and_bad_counted(pair):
    link, s = pair
    assert wait_for(lambda: list(s.liveliness().get("amr/r1/alive", timeout=1.0)))
    for i in range(20):
        s.put("amr/r1/pose", pl.pose_payload([0.01 * i, 0, 3.14], i, time.time()))
    assert wait_for(lambda: link.latest_pose() is not None and link.latest_pose().doc["seq"] == 19)
    assert link.latest_pose().arrival == 20
    for bad in (b"{", b'{"v":1,"w":[1,2]}', b'{"v":2,"w":[0,0,0]}', b"\xff\xfe", b"[]", b'{"v":1,"w":[NaN,0,0]}'):
        s.put("amr/r1/pose", bad)
    assert wait_for(lambda: link.counters()["pose_bad"] == 6)
    assert link.latest_pose().doc["seq"] == 19  # bad samples never replace the good one
    s.put("amr/r1/obstacles", pl.obstacles_payload([[1.0, 2.0]], 3, time.time()))
    assert wait_for(lambda: link.latest_obstacles() is not None)
    assert link.latest_obstacles().doc["obstacles"][0]["p"] == [1.0, 2.0]


def test_publishers_and_flush_on_close(pair):
    link, s = pair
    got = {"state": [], "event": [], "config": []}
    subs = [s.declare_subscriber(f"amr/r1/{k}", lambda smp, k=k: got[k].append(json.loads(smp.payload.to_bytes())))
            for k in got]
    time.sleep(0.3)
    link.publish_config({"v": 1, "build": {"name": "x"}})
    for i in range(10):
        link.publish_state({"v": 1, "seq": i})
    link.publish_event({"v": 1, "kind": "k", "msg": "m"})
    assert wait_for(lambda: len(got["state"]) == 10 and got["event"] and got["config"])
    assert [d["seq"] for d in got["state"]] == list(range(10))
    for x in subs:
        x.undeclare()


def test_state_put_on_the_calling_thread_arrives_and_counts(pair):
    """publish_state_now (the daemon's telemetry thread): encoded and put at once, no publisher thread."""
    link, s = pair
    got = []
    sub = s.declare_subscriber("amr/r1/state", lambda smp: got.append(json.loads(smp.payload.to_bytes())))
    time.sleep(0.3)
    before = link.counters()["published"]
    for i in range(5):
        link.publish_state_now({"v": 1, "seq": i, "state": "IDLE", "t": 0.1 * i})
    assert link.counters()["published"] == before + 5  # counted on return: nothing was queued
    assert wait_for(lambda: len(got) == 5)
    assert [d["seq"] for d in got] == list(range(5)) and link._last_state == ("IDLE", 0.4)
    sub.undeclare()


def test_queries_always_reply(pair):
    link, s = pair
    assert get(s, "amr/r1/cmd/now", b"hi") == [{"v": 1, "ok": True, "result": {"body": "hi"}}]
    assert get(s, "amr/r1/cmd/later") == [{"v": 1, "ok": True, "result": {"applied": True}}]
    assert get(s, "amr/r1/cmd/never") == [{"v": 1, "ok": True, "result": {"accepted": True}}]
    r = get(s, "amr/r1/cmd/boom")
    assert r[0]["ok"] is False and "internal error" in r[0]["error"]
    r = get(s, "amr/r1/cmd/nope")
    assert r[0]["ok"] is False
    r = get(s, "amr/r1/cmd/a/b")
    assert r[0]["ok"] is False
    assert link.counters()["replies"] == link.counters()["queries"] == 6


def test_the_input_callbacks_threads_are_named_and_placed_with_the_helpers(pair, monkeypatch):
    """The pose and obstacle callbacks run on threads of zenoh-python's own, one per subscriber: the link names
    them, and realtime.helper_cpus "loop" puts them on the control thread's CPUs (a callback holding the
    interpreter lock is then never preempted by other load while the loop waits for it)."""
    import os

    from amrd.runtime import realtime

    link, s = pair
    names = dict(link.callback_threads())
    assert set(names) == {"amrd-zenoh-pose", "amrd-zenoh-obstacles"} and all(names.values()), names
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("one CPU: nothing to place")
    reports = realtime.helpers({"cpu_affinity": [cpus[0]], "helper_cpus": "loop"}, [], link.callback_threads())
    assert [r["applied"] for r in reports] == [True, True], reports
    seen = []
    real_parse = pl.parse_pose

    def spy(payload):  # where the pose callback runs: its thread and that thread's CPUs
        seen.append((threading.get_native_id(), frozenset(os.sched_getaffinity(0))))
        return real_parse(payload)
    monkeypatch.setattr(pl, "parse_pose", spy)
    s.put("amr/r1/pose", pl.pose_payload([0.0, 0.0, 0.0], 1, time.time()))
    assert wait_for(lambda: seen)
    assert seen[0] == (names["amrd-zenoh-pose"], frozenset(cpus[:1])), (seen, names)
