"""realtime.zenoh_fifo_priority: zenoh's threads on the pose path (receive threads, the pose callback's
thread) at SCHED_FIFO, the link's own threads and the caller left as they were (amrd.runtime.realtime,
amrd.io.zenoh.link)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import pytest

from amrd.build.config import ConfigError, load_build
from amrd.runtime import realtime

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _fifo_permitted() -> str:
    """'' when this process may set SCHED_FIFO, else why not (the probe restores the policy)."""
    if not hasattr(os, "sched_setscheduler"):
        return "os.sched_setscheduler unavailable on this platform"
    pol, par = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except PermissionError:
        return "SCHED_FIFO not permitted here (needs CAP_SYS_NICE or an RLIMIT_RTPRIO >= 10)"
    os.sched_setscheduler(0, pol, par)
    return ""


needs_fifo = pytest.mark.skipif(bool(_fifo_permitted()), reason=_fifo_permitted() or "permitted")


def test_zenoh_fifo_priority_at_or_above_the_loop_priority_is_refused_naming_the_key():
    b = load_build("paper-n8")
    with pytest.raises(ConfigError) as e:
        b.with_changes(realtime={"sched_fifo_priority": 50, "zenoh_fifo_priority": 50})
    assert "realtime.zenoh_fifo_priority" in str(e.value) and "below" in str(e.value)
    ok = b.with_changes(realtime={"sched_fifo_priority": 80, "zenoh_fifo_priority": 75})
    assert ok.realtime.zenoh_fifo_priority == 75
    assert b.realtime.zenoh_fifo_priority == 0  # off by default


def test_threads_started_fifo_not_permitted_reports_and_still_runs_the_body(monkeypatch):
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    ran = []
    with realtime.threads_started_fifo(40) as r:
        ran.append(True)
    assert ran and r["requested"] == 40 and not r["applied"]
    assert "not permitted" in r["detail"]
    assert "NOT at SCHED_FIFO 40" in realtime.describe_threads(r)


def test_threads_started_fifo_off_touches_nothing():
    before = os.sched_getscheduler(0)
    with realtime.threads_started_fifo(0) as r:
        assert os.sched_getscheduler(0) == before
    assert r["detail"] == "not requested" and r["threads"] == []


@needs_fifo
def test_threads_started_fifo_new_threads_inherit_and_the_caller_is_restored():
    done = threading.Event()
    seen = {}

    def body():
        seen["policy"] = os.sched_getscheduler(0)
        seen["prio"] = os.sched_getparam(0).sched_priority
        done.wait(5.0)

    outer_pol = os.sched_getscheduler(0)
    t = None
    try:
        with realtime.threads_started_fifo(21) as r:
            t = threading.Thread(target=body, name="inherits")
            t.start()
            time.sleep(0.05)
        after = threading.Thread(target=body, name="after")  # started on the restored policy
        assert os.sched_getscheduler(0) == outer_pol
        mine = {x["tid"]: x for x in r["threads"]}
        assert t.native_id in mine and mine[t.native_id]["policy"] == "SCHED_FIFO" and mine[t.native_id]["priority"] == 21
        assert seen == {"policy": os.SCHED_FIFO, "prio": 21}
    finally:
        done.set()
        if t is not None:
            t.join(5.0)
    seen.clear()
    after.start()
    after.join(5.0)
    assert seen["policy"] == outer_pol


# The daemon's zenoh link in a fresh process (zenoh's runtime is per process: the pytest process may have
# started it already), a pose publisher in a second one that connects after the open, as a mocap does.
_DAEMON_SIDE = r"""
import json, os, sys, threading, time
from amrd.io.zenoh.config import loopback
from amrd.io.zenoh.link import ZenohLink
from amrd.runtime import realtime
port, prio = int(sys.argv[1]), int(sys.argv[2])
link = ZenohLink(loopback(port, listen=True), "amr1", fifo_priority=prio, alive_check_s=0.2)
cb = set()
orig = link._on_pose
def spy(sample):
    cb.add(threading.get_native_id())
    orig(sample)
link._on_pose = spy
link.open(lambda *a: None)
print("READY", flush=True)
end = time.monotonic() + 20.0
while time.monotonic() < end and link.counters()["pose_ok"] < 10:
    time.sleep(0.05)
print(json.dumps({"report": link.realtime_report, "threads": realtime.thread_table(), "callback_tids": sorted(cb),
                  "poses": link.counters()["pose_ok"], "main": os.sched_getscheduler(0)}), flush=True)
link.close()
"""

_PUBLISHER = r"""
import sys, time
import zenoh
from amrd import payloads
from amrd.io.zenoh.config import loopback
s = zenoh.open(loopback(int(sys.argv[1]), listen=False))
p = s.declare_publisher(payloads.keys("amr1")["pose"])
for i in range(200):
    p.put(payloads.pose_payload([0.0, 0.0, 0.0], i + 1, time.time()))
    time.sleep(0.01)
s.close()
"""


def _pose_path_threads(prio: int) -> dict:
    pytest.importorskip("zenoh")
    from amrd.io.zenoh.config import free_port

    port = free_port()
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    d = subprocess.Popen([sys.executable, "-c", _DAEMON_SIDE, str(port), str(prio)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    pub = None
    try:
        assert d.stdout.readline().strip() == "READY", d.stderr.read()[-2000:]
        pub = subprocess.Popen([sys.executable, "-c", _PUBLISHER, str(port)], env=env, cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        out, err = d.communicate(timeout=60)
    finally:
        for p in (d, pub):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
    doc = json.loads(out.strip().splitlines()[-1])
    assert doc["poses"] >= 10, err[-2000:]
    return doc


def _by(doc, pred):
    return [t for t in doc["threads"] if pred(t)]


@needs_fifo
def test_zenoh_link_pose_path_threads_run_fifo_and_the_links_own_threads_do_not():
    doc = _pose_path_threads(33)
    rep = doc["report"][0]
    assert rep["knob"] == "zenoh_fifo_priority" and rep["applied"], rep
    rx = _by(doc, lambda t: t["comm"].startswith("rx-"))
    assert rx, doc["threads"]  # started by the acceptor after the open: they inherit its policy
    zen = _by(doc, lambda t: t["python"] is None and t["comm"].split("-")[0] in ("app", "acc", "tx", "rx", "net"))
    assert zen and all(t["policy"] == "SCHED_FIFO" and t["priority"] == 33 for t in zen), zen
    cb = _by(doc, lambda t: t["tid"] in doc["callback_tids"])
    assert cb and all(t["policy"] == "SCHED_FIFO" and t["priority"] == 33 for t in cb), cb
    own = _by(doc, lambda t: t["python"] in ("amrd-zenoh-pub", "amrd-zenoh-reply", "MainThread"))
    assert len(own) == 3 and all(t["policy"] == "SCHED_OTHER" for t in own), own
    assert doc["main"] == os.SCHED_OTHER


def test_zenoh_link_without_the_option_leaves_every_thread_on_sched_other():
    doc = _pose_path_threads(0)
    assert doc["report"][0]["detail"] == "not requested"
    assert doc["threads"] and all(t["policy"] == "SCHED_OTHER" for t in doc["threads"]), doc["threads"]


def test_daemon_reports_the_links_zenoh_fifo_and_an_event_when_not_applied():
    import can

    from amrd.io.links import make_daemon
    from amrd.runtime.clock import SteppedClock, TiedWallClock
    from amrd.runtime.ports import NullNet
    from amrd.testing.lockstep import standin_build

    class Net(NullNet):
        realtime_report = [{"knob": "zenoh_fifo_priority", "requested": 40, "applied": False,
                            "detail": "not permitted (needs CAP_SYS_NICE)", "threads": []}]

    b = standin_build()
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    clock = SteppedClock(100.0)
    d = make_daemon(b, clock=clock, can_bus=bus, net_port=Net(), wall_clock=TiedWallClock(clock))
    try:
        d.open()
        d.run(max_ticks=1)
        assert Net.realtime_report[0] in d.realtime_report
        ev = [e for e in d.events if e["kind"] == "realtime"]
        assert any("zenoh_fifo_priority not applied: not permitted" in e["msg"] for e in ev), ev
    finally:
        d.close()
        bus.shutdown()


def test_hil_mocap_zenoh_threads_are_real_time_only_under_child_priority():
    from hil.procs.mocap_process import zenoh_priority

    b = load_build("paper-n8").with_changes(realtime={"sched_fifo_priority": 80, "zenoh_fifo_priority": 75})
    assert zenoh_priority(b, 70) == 75
    assert zenoh_priority(b, 0) == 0  # the children on default scheduling: zenoh's too
    assert zenoh_priority(load_build("paper-n8"), 70) == 0  # the option off
