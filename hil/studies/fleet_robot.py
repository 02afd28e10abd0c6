"""One robot of `amr-hil fleet` as the fleet sees it: a real-time HIL run (`hil.run.runner.HilRun`: daemon, plant,
virtual nodes, mocap) in a process of its own (`ProcessRobot`, the default: a robot has its own computer) or in
a thread of the fleet's process (`ThreadRobot`). Both answer the same calls:

    r.start()            the robot is made (a process: its imports done); nothing runs yet
    r.begin()            the run begins: its rig opens (`opened` in the snapshot), then it waits
    r.loops()            its loops start (nodes, mocap, daemon) once every rig is open; the daemon gets poses and
                         feedback (`ready` in the snapshot), then it waits
    r.go()               the motion starts (trajectory, start) once every robot is ready
    r.snapshot(cpu) -> {} state, opened, ready, ticks, t_start, seq (of the last telemetry), loop_cpu_s (the daemon's loop
                         thread), cpu_s (with cpu: the robot's process and its selection worker; None in a thread),
                         counters (the zenoh link's), link_events
    r.finish(timeout)    (metrics, error): waits for the run's end, bounded

The child (`python -m hil.studies.fleet_robot`, driven by `hil.procs.child.Child`: one JSON document per line) gets the
scenario and the run's options as its setup line (credentials over the pipe, never on the command line), imports
what the run needs, answers ready, starts the run in a thread at {"op": "begin"}, its loops at {"op": "loops"}, its motion at
{"op": "go"}, and answers {"op": "snapshot"} and {"op": "finish"} from its main thread. The fleet begins every robot once all of
them are made, and starts their loops once every rig is open: N processes importing their code, loading their compiled kernels
(the plant's, the control step's) and spawning their selection workers load the host for seconds, and a robot whose daemon ran
meanwhile fell behind with its nodes (its sends refused by their full receive queue: can_tx at the start). Each robot's process
leads a session of its own (`Child(own_session=True)`): where the kernel shares the CPUs between sessions first
(sched_autogroup_enabled), every robot gets a share of the host as a computer of its own would, instead of the robots and the
control room splitting one session's share against whatever else runs on the host. Every time is `time.monotonic()`, one clock
for every process of the host, so the fleet compares them directly.
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time

from amrd.jsonsafe import json_safe

CLK_TCK = os.sysconf("SC_CLK_TCK")
STARTUP_TIMEOUT_S = 120.0  # the child's imports and zenoh session on a loaded VM
SNAPSHOT_TIMEOUT_S = 5.0
# imported before the child answers ready, so that the run's start at begin costs no imports
PRELOAD = ("can", "pymunk", "zenoh", "amrd.runtime.daemon", "amrd.io.links", "hil.run.rig", "hil.run.runner")
REQUEST_POLL_S = 0.02  # the child's main thread looks for requests this often (it shares the run's GIL)

SUBSTEP_MIN_HZ = 50.0  # the scenario schema's lowest plant.substep_hz
# RunOptions fields the fleet sets for a robot (the rest keep their defaults: real time, nodes in a thread)
OPTION_KEYS = ("duration", "seed", "controller", "build_changes", "zenoh_connect", "zenoh_user", "zenoh_password",
               "zenoh_mode")


def proc_cpu_s(path: str) -> float:
    """utime + stime of a /proc/.../stat file in seconds (0 if it is gone)."""
    try:
        with open(path) as f:
            parts = f.read().rsplit(")", 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / CLK_TCK
    except (OSError, IndexError, ValueError):
        return 0.0


def tree_cpu_s(pid: int, exclude=()) -> float:
    """CPU seconds of process `pid` and of its children (a daemon's selection worker is a process of its own),
    leaving out the pids in `exclude` (the fleet's router)."""
    total = proc_cpu_s(f"/proc/{pid}/stat")
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) in exclude:
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                parts = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if len(parts) > 12 and int(parts[1]) == pid:
            total += (int(parts[11]) + int(parts[12])) / CLK_TCK
    return total


def scaled_scenario(scenario: str, rate_hz: float | None):
    """The scenario, its plant substeps and mocap rate scaled with the control rate when the fleet runs the daemons
    at `rate_hz` instead of the build's: the same physics steps and poses per control period as the scenario's
    own run (paper: 10 substeps and 1 pose per tick), at the cost of the plant's time resolution, not of its
    model."""
    import dataclasses

    from hil.run.scenario import load_scenario

    sc = load_scenario(scenario)
    if rate_hz is None or rate_hz == sc.build.rate_hz:
        return sc
    f = float(rate_hz) / sc.build.rate_hz
    sc.plant = dataclasses.replace(sc.plant, substep_hz=max(SUBSTEP_MIN_HZ, sc.plant.substep_hz * f))
    sc.mocap = dataclasses.replace(sc.mocap, rate_hz=sc.mocap.rate_hz * f)
    return sc


def run_options(opts: dict, gate=None):
    from hil.run.options import RunOptions

    kw = {k: opts[k] for k in OPTION_KEYS if k in opts}
    if "zenoh_connect" in kw:
        kw["zenoh_connect"] = tuple(kw["zenoh_connect"])
    return RunOptions(clock="realtime", progress=False, cyclictest=False, start_gate=gate, **kw)


class ThreadRobot:
    """The run in a thread of this process (every robot shares its GIL and its two cores' share)."""

    def __init__(self, scenario: str, opts: dict):
        from hil.run.options import StartGate
        from hil.run.runner import HilRun

        self.gate = StartGate()
        self.run = HilRun(scaled_scenario(scenario, opts.get("rate_hz")), run_options(opts, self.gate))
        self.metrics: dict | None = None
        self.error: str | None = None
        self._thread = threading.Thread(target=self._main, name=f"fleet-{opts.get('name', 'robot')}", daemon=True)
        self._loop_tid: int | None = None

    def start(self) -> "ThreadRobot":
        return self

    def begin(self) -> None:
        self._thread.start()

    def loops(self) -> None:
        self.gate.loops.set()

    def go(self) -> None:
        self.gate.go.set()

    def _main(self) -> None:
        try:
            self.metrics = self.run.run()
        except BaseException as e:  # reported per robot
            self.error = f"{type(e).__name__}: {e}"

    def snapshot(self, cpu: bool = False) -> dict:
        d = self.run.rig.daemon if self.run.rig is not None else None
        out = daemon_snapshot(d, self)
        out["opened"] = self.gate.opened.is_set()
        out["ready"] = self.gate.ready.is_set()
        out["error"] = self.error
        out["cpu_s"] = None
        return out

    def finish(self, timeout: float) -> tuple[dict | None, str | None]:
        if self._thread.ident is None:
            return None, "the run did not begin"
        self._thread.join(timeout=max(0.1, timeout))
        if self._thread.is_alive() and self.error is None:
            return None, f"the run did not end within {timeout:.0f} s"
        return self.metrics, self.error

    def close(self) -> None:
        pass


def daemon_snapshot(d, holder) -> dict:
    """What the fleet reads of one daemon (None: not open yet). `holder._loop_tid` caches the loop's native id."""
    if d is None:
        return {"state": "not open", "fault_reason": "", "ticks": 0, "t_start": None, "seq": 0, "loop_cpu_s": None, "counters": {},
                "link_events": []}
    cpu = None
    if d._run_thread is not None:
        if holder._loop_tid is None:
            holder._loop_tid = {t.ident: t.native_id for t in threading.enumerate()}.get(d._run_thread)
        if holder._loop_tid is not None:
            cpu = proc_cpu_s(f"/proc/self/task/{holder._loop_tid}/stat")
    net = getattr(d, "net", None)
    return {"state": d.state, "fault_reason": d.fault_reason if d.state == "FAULT" else "",
            "ticks": d.ticks, "t_start": d.t_start,
            "seq": (d.last_telemetry or {}).get("seq", 0), "loop_cpu_s": cpu,
            "counters": net.counters() if net is not None else {},
            "link_events": [{"kind": e.get("kind"), "mono": e.get("mono")}
                            for e in list(getattr(net, "link_events", []))]}


class ProcessRobot:
    """The run in a child process of its own (`python -m hil.studies.fleet_robot`), stopped by its pid at the end."""

    def __init__(self, scenario: str, opts: dict):
        self.scenario, self.opts = scenario, opts
        self.child = None
        self._last: dict | None = None

    def start(self) -> "ProcessRobot":
        from hil.procs.child import Child, ChildError
        from hil.run.options import HilError

        try:
            self.child = Child("hil.studies.fleet_robot", {"scenario": self.scenario, "options": self.opts},
                               timeout=SNAPSHOT_TIMEOUT_S, startup_timeout=STARTUP_TIMEOUT_S, own_session=True)
        except ChildError as e:
            raise HilError(f"robot {self.opts.get('name', '?')}: {e}") from None
        return self

    def begin(self) -> None:
        from hil.procs.child import ChildError
        from hil.run.options import HilError

        if self.child is None:
            return
        try:
            self.child.request(op="begin")
        except (ChildError, ValueError) as e:
            raise HilError(f"robot {self.opts.get('name', '?')}: {e}") from None

    def loops(self) -> None:
        self._ask("loops")

    def go(self) -> None:
        self._ask("go")

    def _ask(self, op: str) -> None:
        from hil.procs.child import ChildError

        if self.child is not None:
            try:
                self.child.request(op=op)
            except (ChildError, ValueError):
                pass  # a robot that is gone is reported by its next snapshot

    @property
    def pid(self) -> int | None:
        return self.child.pid if self.child is not None else None

    def snapshot(self, cpu: bool = False) -> dict:
        """The child's answer; its last one (state "gone") once it ended or stopped answering. `cpu`: with the
        CPU seconds of the robot's process and its selection worker (`cpu_s`)."""
        from hil.procs.child import ChildError

        if self.child is None:
            return {**daemon_snapshot(None, None), "state": "not started", "opened": False, "ready": False, "cpu_s": None}
        try:
            snap = self.child.request(op="snapshot")["snapshot"]
        except (ChildError, ValueError):
            last = dict(self._last or daemon_snapshot(None, None))
            last.update(state="gone", loop_cpu_s=None, error=f"robot process ended: {self.child.stderr_tail(300)}")
            return last
        snap["cpu_s"] = tree_cpu_s(self.child.pid) if cpu else None
        self._last = snap
        return snap

    def finish(self, timeout: float) -> tuple[dict | None, str | None]:
        from hil.procs.child import ChildError

        if self.child is None:
            return None, "the robot's process did not start"
        try:
            rep = self.child.request(op="finish", timeout=max(0.1, timeout))
        except (ChildError, ValueError) as e:
            return None, str(e)
        return rep.get("metrics"), rep.get("error")

    def close(self) -> None:
        if self.child is not None:
            self.child.close()


# ---------------------------------------------------------------- the child process
def _child() -> int:
    out = sys.stdout
    sys.stdout = sys.stderr  # a print anywhere in the run must not break the reply stream
    from hil.procs.child import Requests

    def reply(doc: dict) -> None:
        out.write(json.dumps(json_safe(doc)) + "\n")
        out.flush()

    setup = json.loads(sys.stdin.readline())
    try:
        import importlib

        for mod in PRELOAD:
            importlib.import_module(mod)
        robot = ThreadRobot(setup["scenario"], setup["options"])
    except Exception as e:  # a scenario or option the parent validated cannot fail here, but say it if it does
        reply({"ok": False, "ready": False, "error": f"{type(e).__name__}: {e}"})
        return 2
    reply({"ok": True, "ready": True, "pid": os.getpid()})
    reqs = Requests()
    # bounded: the run ends on its own after its duration; the parent's finish or quit ends this loop earlier
    end = time.monotonic() + float(setup["options"].get("duration") or 60.0) + 600.0
    while time.monotonic() < end:
        items = reqs.take()
        for req in items:
            op = req.get("op")
            if op == "begin":
                if robot._thread.ident is None:
                    robot.begin()
                reply({"ok": True})
            elif op == "loops":
                robot.loops()
                reply({"ok": True})
            elif op == "go":
                robot.go()
                reply({"ok": True})
            elif op == "snapshot":
                reply({"ok": True, "snapshot": robot.snapshot()})
            elif op == "finish":
                metrics, error = robot.finish(timeout=end - time.monotonic())
                reply({"ok": True, "metrics": metrics, "error": error})
                return 0
            elif op == "quit":
                return 0
            else:
                reply({"ok": False, "error": f"unknown op {op!r}"})
        if not items and reqs.eof.is_set():
            return 0  # the parent is gone
        time.sleep(REQUEST_POLL_S)
    return 3


if __name__ == "__main__":
    sys.exit(_child())
