"""Real time with the firmware in its own process (`--clock realtime --nodes process`).

Three processes, three clocks and schedulers:
  this one     the unchanged daemon on the monotonic clock (its own fixed-rate loop, in a thread), its CAN
               bus one end of a cross-process bus (`amrd.testing.socketbus`; on socketcan: the vcan channel itself)
  nodes        the virtual nodes and the plant (`hil.procs.node_process`): Sync-driven, records the run
  mocap        samples the plant's truth from shared memory at its rate, publishes over zenoh
               (`hil.procs.mocap_process`)
This process only starts them, sends the operator's commands to the daemon, and collects the figures:
the daemon's lateness and pose->CAN, the servos' Sync interval and command age (from the nodes), the
feedback age (the daemon's own: its CAN link's, `timing.feedback_age_us`), cyclictest over the same window.
Nothing of the rig runs per tick or per frame in this process: its main thread polls every 0.1 s, the stall
canary wakes every `canary_period` (hil.results.attribution), a soak's telemetry subscriber takes the daemon's
documents at zenoh.telemetry_hz.

Scenarios that inject faults need the plant, nodes and mocap in one process (`hil.world.faults`) and are
refused here."""
from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np

from amrd.bench.cyclictest import Cyclictest

from hil.results.attribution import Canary, canary_cpus, canary_period, witness_threshold
from hil.procs.child import Child, ChildError, memory_kb
from hil.results.cpu_usage import Sampler
from hil.run.drive import Drive
from hil.run.options import HilError, parse_bus, traced
from hil.run.rig import Rig, close_parts
from amrd.io.links import make_daemon
from amrd.io.zenoh.config import free_port, loopback
from amrd.runtime import phaselock
from amrd.runtime.clock import MonotonicClock, SystemWallClock
from amrd.runtime.daemon import Daemon
from amrd.runtime.realtime import describe_threads
from hil.procs import truth_shm
from hil.procs.node_process import decode_result
from amrd.testing.socketbus import SocketBus, socket_pair
from hil.procs.xbus import multi
from hil.results.soak import RssSeries, rss_summary
from hil.run.recording import REALTIME_EVERY_S

READY_TIMEOUT_S = 60.0  # the first pose and feedback (minutes of imports in an emulated guest are before this)
JOIN_TIMEOUT_S = 5.0
STARTUP_TIMEOUT_S = 600.0  # a child's imports + zenoh session: minutes in a software-emulated guest
SLACK_S = 120.0  # a child ends on its own this long after the run should have


class XprocRig(Rig):
    """The daemon here; nodes + plant and mocap in child processes. After `collect()`, `plant`, `nodes`,
    `mocap` and `faults` are summaries with what the metrics read of them."""

    def _open(self, seed: int) -> None:
        import zenoh



        sc, b, o = self.sc, self.build, self.opts
        if sc.faults:
            raise HilError(f"--nodes process: scenario {sc.name!r} injects faults, which need the plant, nodes and "
                           f"mocap in one process; run it with --nodes thread")
        self.nodes_proc = self.mocap_proc = None
        self.plant = self.nodes = self.mocap = None
        self.faults = SimpleNamespace(log=[], update=lambda tau, now: None)
        iface, chan = parse_bus(o.bus)
        buses = b.can.buses or [{"channel": chan}]
        child_ends = []
        if iface == "virtual":  # one socket pair per bus; the nodes' process gets the other ends
            mine = []
            for _ in buses:
                m, c = socket_pair()
                mine.append(SocketBus(m))
                child_ends.append(c)
            bus_setup = {"bus": "socket", "bus_fds": [c.fileno() for c in child_ends]}
        else:
            import can

            mine = [can.Bus(interface="socketcan", channel=x["channel"], **({"fd": True} if b.can.fd else {}))
                    for x in buses] if b.can.buses else [can.Bus(interface="socketcan", channel=chan)]
            bus_setup = {"bus": o.bus, "bus_fds": None}
        self.bus_daemon = multi(mine, b) if b.can.buses else mine[0]
        self.bus_nodes = None
        self.port = free_port()
        self.clock = MonotonicClock()
        self.wall = SystemWallClock()
        self.daemon = make_daemon(b, clock=self.clock, can_bus=self.bus_daemon,
                             zenoh_config=loopback(self.port, listen=True), wall_clock=self.wall)
        self.phase_lock = phaselock.attach(self.daemon, b)
        self.daemon.open()
        self.session = zenoh.open(loopback(self.port, listen=False))  # the operator's view (soak: telemetry)
        max_obs = max(1, len(sc.obstacles))
        truth_fd = truth_shm.create(max_obs)
        seconds = (self.opts.duration or sc.duration_s) + SLACK_S
        common = {"build": b.raw, "scenario": sc.raw, "source": sc.source, "seed": seed, "zenoh_port": self.port,
                  "truth_fd": truth_fd, "max_obstacles": max_obs, "seconds": seconds, "priority": o.child_priority}
        try:
            fds = [truth_fd] + [c.fileno() for c in child_ends]
            self.nodes_proc = Child("hil.procs.node_process", {**common, **bus_setup, "soak": o.soak,
                                                         "keep_series": o.keep_series, "max_record": o.max_record,
                                                         "trace_memory": o.soak and traced(o.trace_memory, "nodes"),
                                                         "warmup_s": o.warmup_s},
                                    pass_fds=fds, startup_timeout=STARTUP_TIMEOUT_S, cpus=o.child_cpus)
            self.mocap_proc = Child("hil.procs.mocap_process", common, pass_fds=[truth_fd], startup_timeout=STARTUP_TIMEOUT_S,
                                    cpus=o.child_cpus)
        except ChildError as e:
            raise HilError(str(e)) from None
        finally:
            import os

            os.close(truth_fd)
            for c in child_ends:
                c.close()

    def freeze_obstacles(self, frozen: bool) -> None:
        pass  # the plant is the nodes' process's: its obstacles start moving at "begin"

    def collect(self) -> dict:
        """Finish both children; fill the summaries the metrics read. Returns the nodes' result."""

        res = decode_result(self.nodes_proc.request(op="finish", timeout=60.0)["result"])
        mc = self.mocap_proc.request(op="finish")
        c = res["counters"]
        radii = np.array([float(o.radius) for o in self.sc.obstacles])  # the plant's obstacles are the scenario's
        self.plant = SimpleNamespace(contacts=res["contacts"], slip_summary=lambda: res["slip_summary"],
                                     pitch_transition_s=res["pitch_transition_s"], obstacle_radii=lambda: radii,
                                     support_summary=lambda: res["support_summary"])
        self.nodes = SimpleNamespace(counters=SimpleNamespace(**c),
                                     nodes=[SimpleNamespace(stats=SimpleNamespace(**s)) for s in res["node_stats"]],
                                     states=lambda: [SimpleNamespace(name=n) for n in res["node_states"]])
        self.mocap = SimpleNamespace(sampled=mc["sampled"], published=mc["published"], dropped=mc["dropped"],
                                     torn_reads=mc.get("torn_reads", 0))
        return res

    def close(self) -> None:
        close_parts((self.daemon, "close"), (getattr(self, "session", None), "close"),
                    (getattr(self, "mocap_proc", None), "close"),
                    (getattr(self, "nodes_proc", None), "close"), (getattr(self, "bus_daemon", None), "shutdown"))


class RemoteRecorder:
    """The recording, made in the nodes' process (every REALTIME_EVERY_S); `arrays()` / `summary` once `load()`ed."""

    def __init__(self):
        self.series: dict = {}
        self.summary = None
        self.every_s = REALTIME_EVERY_S

    def clear(self) -> None:
        pass

    def load(self, res: dict) -> None:
        self.series, self.summary = res["series"], res["summary"]

    def arrays(self) -> dict:
        return self.series


class CrossProcess(Drive):
    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.cyclictest = None
        self.cyclictest_result = None
        self.servo_timing: dict = {}
        self.child_rss: dict = {"nodes": RssSeries(), "mocap": RssSeries()}  # a soak samples them itself

    def run(self) -> None:
        rig = self.rig
        dthread = threading.Thread(target=rig.daemon.run, name="amrd-loop", daemon=True)
        dthread.start()
        try:
            thr = witness_threshold(rig.build)  # the trips' stall witnesses, as in the in-process mode
            self.canary = Canary(canary_period(rig.build), thr, cpus=canary_cpus(rig.build))  # (hil.results.attribution)
            self.canary.start()
            self._start()
            ct = Cyclictest(self.duration, int(round(self.dt * 1e6)), verbose=True) if self.opts.cyclictest else None
            if ct:
                ct.start()
            self.cyclictest = ct
            cpu = Sampler(rig.daemon.selector.worker_pid)
            cpu.start()
            wall0 = time.monotonic()
            end = wall0 + self.duration
            next_rss = wall0
            while time.monotonic() < end:
                time.sleep(0.1)
                now = time.monotonic()
                self.tau = now - self.t_start
                self.progress(self.tau)
                self.trips.poll()  # the daemon's events are a bounded deque: every transition is read in time
                if self.soak is not None:
                    self.soak.sample(now - wall0, self.tau)
                if self.soak is None and now >= next_rss:
                    next_rss = now + self.opts.rss_every_s
                    for k, ch in (("nodes", rig.nodes_proc), ("mocap", rig.mocap_proc)):
                        self.child_rss[k].add(now - wall0, memory_kb(ch.pid), ch.pid)
                if rig.nodes_proc.proc.poll() is not None or rig.mocap_proc.proc.poll() is not None:
                    raise HilError("a HIL child process ended during the run: "
                                   + (rig.nodes_proc.stderr_tail() or rig.mocap_proc.stderr_tail()))
            self.progress(self.tau, final=True)
            self.trips.poll()
            self.t_end = time.monotonic()  # the witnesses' coverage ends here: later trips are the teardown's
            cpu_use = cpu.stop()
            # the loop's figures end with the window: the rig's own work that follows (cyclictest's output
            # parsed, the children's results) is never measured as the daemon's missed periods
            rig.daemon.request_shutdown()
            dthread.join(timeout=JOIN_TIMEOUT_S)
            self.cyclictest_result = ct.stop() if ct else None
            fb = rig.daemon.feedback_age.stats(1e6)  # the daemon's CAN link's, one sample per read
        finally:
            if self.canary is not None:
                self.canary.stop()
            rig.daemon.request_shutdown()
            dthread.join(timeout=JOIN_TIMEOUT_S)
        try:
            res = rig.collect()
        except ChildError as e:
            raise HilError(str(e)) from None
        self.recorder.load(res)
        self.servo_timing = {**res["timing"], "feedback_age_us": fb, "nodes": "process",
                             "child_rss_kb": {k: rss_summary(v) for k, v in self.child_rss.items() if len(v)}}
        self.servo_timing["child_rss_kb"]["nodes_self"] = res["rss_kb"]
        if res.get("memtrace") is not None:
            self.memtrace_nodes = res["memtrace"]  # --trace-memory: the nodes' process's own
        self.servo_timing["cpu"] = cpu_use  # this process's threads (daemon / rig) and the selection worker
        self.servo_timing["child_sched"] = {"nodes": rig.nodes_proc.sched, "mocap": rig.mocap_proc.sched,
                                            "daemon": daemon_sched(rig.daemon.realtime_report)}

    def _start(self) -> None:
        """Wait (bounded) for the daemon to be ready, preroll, trajectory + start, then the nodes' "begin"."""
        rig = self.rig
        if not rig.wait_daemon_ready(READY_TIMEOUT_S):
            d = rig.daemon
            raise HilError(f"daemon not ready within {READY_TIMEOUT_S:g} s: pose {'yes' if d.w is not None else 'no'}, "
                           f"faults {d.faults}; nodes: {rig.nodes_proc.stderr_tail(300)}")
        time.sleep(self.opts.preroll_s)
        self.replies["trajectory"] = rig.command("trajectory", self.trajectory)
        self.replies["start"] = self.start_command()
        self._check_started()
        t0 = rig.daemon.t_start
        self.t_start = t0 if t0 is not None else rig.clock.now()
        try:
            rep = rig.nodes_proc.request(op="begin", t_start=self.t_start)
        except ChildError as e:
            raise HilError(str(e)) from None
        self.w_start = np.asarray(rep["w_start"], dtype=float)
        rig.daemon.loop.lateness.clear()  # the lateness figures cover the motion only
        rig.daemon.pose_to_can.clear()
        rig.daemon.tick_ring.clear()  # so do the tick's duration and its split
        rig.daemon.split.clear()
        rig.daemon.feedback_age.clear()


def daemon_sched(report: list) -> str:
    """The daemon's requested real-time knobs, one line: 'sched_fifo_priority: SCHED_FIFO priority 80; ...'."""

    parts = []
    for r in report:
        if not r.get("requested"):
            continue
        extra = f" ({describe_threads(r)})" if "threads" in r and r["applied"] else ""
        parts.append(f"{r['knob']}: {r['detail']}{extra}")
    return "; ".join(parts) or "SCHED_OTHER (nothing requested)"
