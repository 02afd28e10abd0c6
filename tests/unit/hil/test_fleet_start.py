"""The fleet's start sequence (every rig open before any robot's loops start, every robot ready before the motions
start) with stand-in robots, and a robot's process leading a session of its own (hil.procs.child)."""
from __future__ import annotations

import json
import os
import textwrap
import threading

import pytest

from hil.procs.child import Child
from hil.studies.fleet import Fleet, FleetOptions


class StandIn:
    """A robot that opens its rig after `open_after` snapshots and is ready `ready_after` snapshots after its
    loops started; every call goes to the shared log."""

    def __init__(self, name: str, log: list, lock, open_after: int, ready_after: int):
        self.name, self.log, self.lock = name, log, lock
        self.open_after, self.ready_after = open_after, ready_after
        self.snaps = 0
        self.looping_since = None

    def _note(self, op: str) -> None:
        with self.lock:
            self.log.append((op, self.name))

    def start(self):
        self._note("start")
        return self

    def begin(self) -> None:
        self._note("begin")

    def loops(self) -> None:
        self._note("loops")
        self.looping_since = self.snaps

    def go(self) -> None:
        self._note("go")

    def snapshot(self, cpu: bool = False) -> dict:
        self.snaps += 1
        opened = self.snaps > self.open_after
        ready = self.looping_since is not None and self.snaps > self.looping_since + self.ready_after
        if opened:
            self._note("opened")
        if ready:
            self._note("ready")
        return {"state": "IDLE", "opened": opened, "ready": ready, "ticks": 0, "t_start": None, "seq": 0,
                "loop_cpu_s": None, "cpu_s": None, "counters": {}, "link_events": [], "error": None}

    def close(self) -> None:
        pass


def test_no_robot_loops_before_every_rig_is_open_and_no_motion_before_every_robot_is_ready():
    log: list = []
    lock = threading.Lock()
    fleet = Fleet(FleetOptions(robots=3))
    # the last robot opens its rig three snapshots after the first: the first must not run meanwhile
    fleet.robots = [StandIn(n, log, lock, open_after=k, ready_after=2 - k) for k, n in enumerate(fleet.names)]
    fleet._start_all()
    ops = [op for op, _ in log]
    last_open = max(i for i, (op, name) in enumerate(log) if op == "opened" and
                    not any(o == "opened" and m == name for o, m in log[:i]))
    first_loops = ops.index("loops")
    assert first_loops > last_open, log  # every rig open before the first robot's loops
    assert ops.count("loops") == 3 and ops.count("go") == 3
    first_go = ops.index("go")
    for name in fleet.names:  # every robot ready after its loops, before the first motion
        assert any(op == "ready" and n == name for op, n in log[first_loops:first_go]), (name, log)


CHILD = textwrap.dedent("""
    import json, os, sys
    sys.stdin.readline()
    print(json.dumps({"ok": True, "ready": True, "pid": os.getpid()}), flush=True)
    for line in sys.stdin:
        if json.loads(line).get("op") == "quit":
            break
        print(json.dumps({"ok": True, "sid": os.getsid(0)}), flush=True)
""")


@pytest.mark.parametrize("own", [True, False])
def test_a_child_leads_a_session_of_its_own_when_asked(tmp_path, monkeypatch, own):
    (tmp_path / "session_probe.py").write_text(CHILD)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    child = Child("session_probe", {}, timeout=10.0, startup_timeout=10.0, own_session=own)
    try:
        sid = child.request(op="sid")["sid"]
    finally:
        child.close()
    assert (sid == child.pid) is own and (sid == os.getsid(0)) is not own, json.dumps({"sid": sid, "pid": child.pid})
