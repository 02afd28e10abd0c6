"""The HIL runner: the unchanged daemon drives the pymunk plant through the CAN protocol, fed by the mocap
emulator over zenoh (loopback only).

Lock-step (`clock="lockstep"`): the daemon runs on an `amrd.runtime.clock.SteppedClock`; each control
period the runner (1) applies due faults, (2) lets the mocap publish what is due and waits (bounded) until
the daemon's zenoh link holds exactly that sample, (3) calls `daemon.tick()` (read -> update -> write:
commands + SYNC), (4) lets the virtual nodes handle the frames — at the SYNC the plant is advanced to the
SYNC's time under the previous commands, the new commands are applied and the feedback sent —, (5) records
the daemon's telemetry and the plant's ground truth, (6) advances the clock by one period. Selection runs
inline (a configuration choice), so a run is a deterministic function of the scenario and the seed, and
faster than real time.

Real time (`clock="realtime"`): `daemon.run()` on the monotonic clock in its own thread (the daemon's own
fixed-rate loop); the nodes thread blocks on the bus and advances the plant at every SYNC by the elapsed
monotonic time; a mocap thread publishes at its rate. The daemon's telemetry is received over zenoh.
`cyclictest` (if on PATH) runs alongside for the same duration so that the daemon's wake-up lateness can be
judged against the OS's own (docs/design.md §Time).

Nothing here is an `if hil:` in the daemon: the HIL only passes an open python-can bus, a zenoh config
(tcp/127.0.0.1 on a free port, no scouting) and a clock, and changes build sections (telemetry rate, selection
worker) through `Build.with_changes`.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from amrd.config import Build
from amrd.control.trajectory import Hold, Line, paper_trajectory
from amrd import payloads
from amrd.io.zenoh_config import free_port, loopback
from amrd.model.kinematics import axis_points

from . import foxglove_mcap
from .faults import FaultInjector
from .mocap import Mocap
from .nodes import VirtualNodes
from .plant import Plant
from .scenario import Scenario, load_scenario
from .slip import split_slip, transition_mask

# metrics that must be identical between two lock-step runs with the same seed (wall-clock figures excluded)
DETERMINISTIC_KEYS = (
    "collisions", "contacts_physical", "d_min_m", "d_min_after_m", "clearance_min_m", "head_error_rms_m",
    "head_error_max_m",
    "stability_violations", "stability_margin_min_m", "max_jump_phi_dot", "max_jump_rho_dot", "mode_switches",
    "ticks", "running_ticks", "final_state", "slip", "slip_transition", "slip_steady", "frames",
)

# build changes of the grounded baseline: a mode table of the all-grounded mode alone (no axis ever lifts)
GROUNDED_BASELINE = {"modes": {"table": "reduced", "reduced": [[]]}}


@dataclass
class RunOptions:
    bus: str = "virtual"  # "virtual" | "socketcan:CHANNEL"
    clock: str = "lockstep"  # "lockstep" | "realtime"
    duration: float | None = None
    seed: int | None = None
    controller: str | None = None
    report_dir: str | None = None
    progress: bool | None = None  # None: only when stderr is a terminal
    soak: bool = False  # loop the obstacle pass (repeat every scenario duration)
    preroll_s: float = 0.3
    ack_timeout_s: float = 2.0
    cyclictest: bool = True
    keep_series: bool = True
    max_record: int = 200_000
    rss_every_s: float = 5.0
    build_changes: dict = field(default_factory=dict)


class HilError(RuntimeError):
    pass


def _reference(sc: Scenario, w_start: np.ndarray):
    ref = sc.reference
    if ref["type"] == "paper":
        return paper_trajectory()
    if ref["type"] == "line":
        return Line(tuple(float(x) for x in w_start), 0.0, ref["speed"])
    return Hold(tuple(float(x) for x in w_start))


def _pct(a, qs=(50, 99)):
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return {f"p{q}": 0.0 for q in qs} | {"max": 0.0}
    out = {f"p{q}": float(np.percentile(a, q)) for q in qs}
    out["max"] = float(a.max())
    return out


def _rss_kb() -> int:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def prepared_build(sc: Scenario, opts: RunOptions) -> Build:
    """The scenario's build with the HIL's configuration: controller, telemetry every tick (lock-step),
    inline selection (lock-step determinism), CAN interface/channel from --bus."""
    b = sc.build
    changes: dict = {"control": {"controller": opts.controller or sc.controller}}
    z = {}
    if opts.clock == "lockstep":
        z["telemetry_hz"] = b.rate_hz
        changes["realtime"] = {"selection_worker": "inline"}
    else:
        z["telemetry_hz"] = b.rate_hz
    changes["zenoh"] = z
    iface, chan = parse_bus(opts.bus)
    changes["can"] = {"interface": iface, "channel": chan or b.section("can")["channel"]}
    for k, v in opts.build_changes.items():
        changes[k] = {**changes.get(k, {}), **v} if isinstance(v, dict) else v
    return b.with_changes(**changes)


def parse_bus(spec: str) -> tuple[str, str | None]:
    if spec == "virtual":
        return "virtual", None
    if spec.startswith("socketcan:") and len(spec) > len("socketcan:"):
        return "socketcan", spec.split(":", 1)[1]
    raise HilError(f"--bus: got {spec!r}, expected 'virtual' or 'socketcan:CHANNEL' (e.g. socketcan:vcan0)")


def open_buses(spec: str):
    """(daemon bus, nodes bus): two python-can bus objects on the same channel."""
    import can

    iface, chan = parse_bus(spec)
    if iface == "virtual":
        ch = f"amr-hil-{uuid.uuid4().hex[:12]}"
        return can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    a = can.Bus(interface="socketcan", channel=chan)
    try:
        b = can.Bus(interface="socketcan", channel=chan)
    except Exception:
        a.shutdown()
        raise
    return a, b


class Cyclictest:
    """`cyclictest` as a bounded subprocess (duration -D, interval = the control period), stopped by its pid."""

    def __init__(self, duration_s: float, interval_us: int, max_us: int = 200_000):
        self.exe = shutil.which("cyclictest")
        self.proc = None
        self.hist = None
        self.duration = max(1, int(math.ceil(duration_s)))
        self.interval = int(interval_us)
        self.max_us = int(max_us)
        self.error = None if self.exe else "cyclictest not on PATH (Debian package rt-tests)"

    def start(self) -> None:
        if not self.exe:
            return
        fd, self.hist = tempfile.mkstemp(prefix="amr-hil-cyclictest-", suffix=".txt")
        os.close(fd)
        cmd = [self.exe, "-q", f"-D{self.duration}", f"-i{self.interval}", f"-h{self.max_us}", "-m",
               f"--histfile={self.hist}"]
        try:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        except OSError as e:
            self.error = f"cyclictest did not start: {e}"
            self.proc = None

    def stop(self, timeout: float = 10.0) -> dict | None:
        if self.proc is None:
            return None
        try:
            out, err = self.proc.communicate(timeout=self.duration + timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGINT)  # makes it dump its histogram
            try:
                out, err = self.proc.communicate(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                out, err = self.proc.communicate()
        try:
            return self._parse()
        finally:
            try:
                os.unlink(self.hist)
            except OSError:
                pass

    def _parse(self) -> dict | None:
        buckets, counts, overflow, mx = [], [], 0, None
        try:
            with open(self.hist) as f:
                for line in f:
                    if line.startswith("#"):
                        if "Histogram Overflows" in line:
                            overflow = int(line.split(":")[1].split()[0])
                        elif "Max Latencies" in line:
                            mx = int(line.split(":")[1].split()[0])
                        continue
                    parts = line.split()
                    if len(parts) >= 2 and parts[0].isdigit():
                        c = int(parts[1])
                        if c:
                            buckets.append(int(parts[0]))
                            counts.append(c)
        except OSError as e:
            self.error = f"cyclictest histogram not readable: {e}"
            return None
        total = sum(counts) + overflow
        if total == 0:
            self.error = "cyclictest produced no samples"
            return None
        cum = np.cumsum(counts)

        def pct(q):
            k = q / 100.0 * total
            i = int(np.searchsorted(cum, k))
            return float(buckets[i]) if i < len(buckets) else float(self.max_us)

        return {"p50": pct(50), "p99": pct(99), "max": float(mx if mx is not None else (buckets[-1] if buckets else 0)),
                "samples": int(total), "overflows": int(overflow), "interval_us": self.interval}


class HilRun:
    """One HIL run. `run()` -> metrics dict; `series` holds the recorded time series afterwards."""

    def __init__(self, scenario: Scenario | str, opts: RunOptions | None = None):
        self.sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.o = opts or RunOptions()
        if self.o.clock not in ("lockstep", "realtime"):
            raise HilError(f"--clock: got {self.o.clock!r}, expected lockstep or realtime")
        self.build = prepared_build(self.sc, self.o)
        self.seed = self.sc.seed if self.o.seed is None else int(self.o.seed)
        self.duration = float(self.o.duration if self.o.duration is not None else self.sc.duration_s)
        self.dt = 1.0 / self.build.rate_hz
        self.series: dict = {}
        self.metrics: dict = {}
        self._rec = {k: [] for k in ("t", "state", "w", "w_d", "phi", "u", "lifted", "mode", "s", "V", "d_min",
                                      "obstacles", "w_true", "phi_true", "margin", "clearance", "dmin_true",
                                      "lifted_true", "wire_u", "phi_dot_true", "v_head", "slip_lat", "slip_travel",
                                      "slip_vmax", "in_transition")}
        self._lock = threading.Lock()
        self.events: list = []
        self.rss: list[tuple[float, int]] = []
        self.ack_timeouts = 0
        self.progress = self.o.progress if self.o.progress is not None else sys.stderr.isatty()
        self.t_start = None  # clock time of the start command's tick
        self.tau = 0.0

    # ------------------------------------------------------------------ setup / teardown
    def _setup(self):
        from amrd.runtime.clock import MonotonicClock, SteppedClock, SystemWallClock, TiedWallClock
        from amrd.runtime.daemon import Daemon
        import zenoh

        sc, b = self.sc, self.build
        for s in sc.obstacles:
            s.repeat_s = (sc.soak_repeat_s or sc.duration_s) if self.o.soak else None
        self.plant = Plant(b, sc.plant, w0=sc.w0, phi0=sc.phi0, obstacles=sc.obstacles)
        self._obst_vel = [tuple(o.vel) for o in sc.obstacles]
        self._freeze_obstacles(True)
        self.bus_daemon, self.bus_nodes = open_buses(self.o.bus)
        sync_timeout = 0.1 if self.o.clock == "lockstep" else 0.5  # real time: survive the VM's CPU steals
        self.nodes = VirtualNodes(b, self.plant, self.bus_nodes, seed=self.seed, sync_timeout=sync_timeout)
        self.nodes.max_record = 0 if self.o.soak else self.o.max_record
        self.nodes.record_applied = not self.o.soak
        self.port = free_port()
        self.clock = SteppedClock(0.0) if self.o.clock == "lockstep" else MonotonicClock()
        # pose stamps: virtual UNIX time in lock-step (ages are virtual, deterministic), the host's otherwise
        self.wall = TiedWallClock(self.clock) if self.o.clock == "lockstep" else SystemWallClock()
        self.daemon = Daemon(b, clock=self.clock, can_bus=self.bus_daemon, zenoh_config=loopback(self.port, listen=True),
                             wall_clock=self.wall)
        self.daemon.open()
        self.session = None
        for _ in range(50):  # the daemon listens now; connect (bounded retries)
            try:
                self.session = zenoh.open(loopback(self.port, listen=False))
                break
            except Exception:
                time.sleep(0.05)
        if self.session is None:
            raise HilError(f"cannot connect a zenoh session to the daemon on tcp/127.0.0.1:{self.port}")
        self.mocap = Mocap(self.plant, sc.mocap, b.section("zenoh")["robot"], self.session, seed=self.seed + 1,
                           wall=self.wall)
        self.faults = FaultInjector(sc.faults, self.plant, self.nodes, self.mocap, self._command)
        self._state_docs: list = []
        if self.o.clock == "realtime":
            keys = payloads.keys(b.section("zenoh")["robot"])
            self._sub = self.session.declare_subscriber(keys["state"], self._on_state)
        self.nodes.step_plant_on_sync(max_dt=None if self.o.clock == "lockstep" else 5.0 * self.dt, lock=self._lock)

    def _teardown(self):
        for f in (lambda: self.daemon.close(), lambda: self.mocap.close(),
                  lambda: self.session.close() if self.session else None,
                  lambda: self.bus_nodes.shutdown(), lambda: self.bus_daemon.shutdown()):
            try:
                f()
            except Exception:
                pass

    def _freeze_obstacles(self, frozen: bool):
        for ob, v in zip(self.plant.obstacles, self._obst_vel):
            ob.velocity = (0.0, 0.0) if frozen else v

    def _on_state(self, sample):
        if self.o.soak or not self.o.keep_series:  # bounded memory: only the latest telemetry document
            try:
                doc = payloads.loads(sample.payload.to_bytes(), "state")
            except Exception:
                return
            if self._state_docs:
                self._state_docs[0] = doc
            else:
                self._state_docs.append(doc)
            return
        if len(self._state_docs) < self.o.max_record:
            try:
                self._state_docs.append(payloads.loads(sample.payload.to_bytes(), "state"))
            except Exception:
                pass

    def _command(self, verb: str, payload: bytes | dict = b""):
        if isinstance(payload, dict):
            payload = payloads.dumps(payload)
        rep = self.daemon.handle_command(verb, payload)
        try:
            return payloads.loads(rep, "reply")
        except Exception:
            return {"ok": False, "error": repr(rep)}

    # ------------------------------------------------------------------ lock-step handshake
    def _wait_ack(self, pose_seq: int, obs_seq: int) -> None:
        """Lock-step determinism: block (bounded) until the daemon's zenoh link holds exactly these samples."""
        net = self.daemon.net
        end = time.monotonic() + self.o.ack_timeout_s
        while True:
            p = net.latest_pose()
            o = net.latest_obstacles() if obs_seq else None
            ok_p = p is not None and p.doc.get("seq") == pose_seq
            ok_o = not obs_seq or (o is not None and o.doc.get("seq") == obs_seq)
            if ok_p and ok_o:
                return
            if time.monotonic() > end:
                self.ack_timeouts += 1
                return
            time.sleep(0.0002)

    def _connect_mocap(self) -> None:
        """Publish the initial pose until the daemon's subscriber has it (zenoh route establishment, wall time)."""
        w = self.plant.w()
        obs = self.plant.obstacle_positions()
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            stamp = self.wall.now()
            self.mocap._pub_pose.put(payloads.pose_payload(w, 0, stamp))
            if obs.shape[0]:
                self.mocap._pub_obs.put(payloads.obstacles_payload(obs, 0, stamp, ids=[s.id for s in self.sc.obstacles]))
            time.sleep(0.02)
            p, o = self.daemon.net.latest_pose(), self.daemon.net.latest_obstacles()
            if p is not None and (not obs.shape[0] or o is not None):
                return
        raise HilError("the daemon did not receive the mocap's samples over zenoh within 10 s")

    # ------------------------------------------------------------------ recording
    def _record(self, now: float, doc: dict | None):
        foxglove_mcap.tap(self, doc)  # --report: the MCAP recording of the telemetry and events
        if len(self._rec["t"]) >= self.o.max_record or not self.o.keep_series:
            self._record_summary_only(doc)
            return
        tr = self.plant.truth()
        r = self._rec
        n, nw = self.build.n, self.build.n_w
        r["t"].append(self.tau)
        st = doc.get("state") if doc else None
        r["state"].append(st or "?")

        def arr(key, size, default=np.nan):
            v = doc.get(key) if doc else None
            if v is None:
                return np.full(size, default)
            return np.array([default if x is None else x for x in v], dtype=float)

        r["w"].append(arr("w", 3))
        r["w_d"].append(arr("w_d", 3))
        r["phi"].append(arr("phi", n))
        r["u"].append(arr("u", n + nw, 0.0))
        r["lifted"].append(np.array(doc.get("lifted") if doc and doc.get("lifted") else [False] * n, dtype=bool))
        r["mode"].append(int(doc.get("mode", 0)) if doc else 0)
        for k in ("s", "V", "d_min"):
            v = doc.get(k) if doc else None
            r[k].append(np.nan if v is None else float(v))
        r["obstacles"].append(tr.obstacles.copy())
        r["w_true"].append(tr.w)
        r["phi_true"].append(tr.phi)
        r["margin"].append(tr.margin)
        r["clearance"].append(tr.clearance)
        if tr.obstacles.shape[0]:
            ax = axis_points(self.build, tr.w, tr.phi)
            d = np.hypot(*(ax[None, :, :] - tr.obstacles[:, None, :]).transpose(2, 0, 1)).min()
        else:
            d = np.inf
        r["dmin_true"].append(float(d))
        r["lifted_true"].append(tr.lifted.copy())
        r["wire_u"].append(np.concatenate((self.plant.yaw_cmd, self.plant.wheel_cmd)))
        r["phi_dot_true"].append(self.plant.phi_dot())
        v = self.plant.head.velocity
        r["v_head"].append(math.hypot(v.x, v.y))
        sl = self.plant.take_slip_sample()
        r["slip_lat"].append(sl["lateral_m"])
        r["slip_travel"].append(sl["travel_m"])
        r["slip_vmax"].append(sl["lat_speed_max"])
        r["in_transition"].append(sl["transition"])

    def _record_summary_only(self, doc):
        """Soak: keep running extrema instead of series (bounded memory)."""
        tr = self.plant.truth()
        s = self.__dict__.setdefault("_soak", {"clearance_min": math.inf, "collisions": 0, "in_coll": False,
                                               "margin_min": math.inf, "violations": 0, "err_max": 0.0})
        s["clearance_min"] = min(s["clearance_min"], tr.clearance)
        c = tr.clearance < 0
        if c and not s["in_coll"]:
            s["collisions"] += 1
            if not (doc and doc.get("state") == "RUNNING"):
                s["collisions_not_running"] = s.get("collisions_not_running", 0) + 1
        s["in_coll"] = c
        if doc and doc.get("state") == "RUNNING":
            s["margin_min"] = min(s["margin_min"], tr.margin)
            s["violations"] += tr.margin <= 0
            if doc.get("w_d"):
                s["err_max"] = max(s["err_max"], math.hypot(tr.w[0] - doc["w_d"][0], tr.w[1] - doc["w_d"][1]))

    # ------------------------------------------------------------------ progress
    def _progress(self, final: bool = False):
        if not self.progress:
            return
        now = time.monotonic()
        if not final and now - getattr(self, "_last_prog", 0.0) < 0.25:
            return
        self._last_prog = now
        d = self.daemon
        st = d.stats
        msg = (f"\r[amr-hil] {self.sc.name} {self.o.clock} t={self.tau:6.2f}/{self.duration:.1f} s  "
               f"state={d.state:<8} mode={d.table.label(d.mode)[:14]:<14} ticks={st['ticks']} overruns={st['overruns']}")
        sys.stderr.write(msg + ("\n" if final else ""))
        sys.stderr.flush()

    # ------------------------------------------------------------------ lock-step
    def _lockstep_tick(self) -> None:
        now = self.clock.now()
        if self.t_start is not None:
            self.tau = now - self.t_start
            self.faults.update(self.tau, now)
        before_p, before_o = self.mocap.seq, self.mocap.obs_seq
        self.mocap.update(now)
        if self.mocap.seq != before_p or self.mocap.obs_seq != before_o:
            self._wait_ack(self.mocap.seq, self.mocap.obs_seq if self.mocap.obs_seq != before_o else 0)
        self.daemon.tick()
        if self.o.bus == "virtual":
            self.nodes.pump(now)
        else:  # a real socket: the frames arrive asynchronously; wait (bounded) for this tick's SYNC
            self.nodes.wait_sync(lambda: now, timeout=2.0)
            self.nodes.pump(now)
        self._record(now, self.daemon.last_telemetry)
        self.clock.advance(self.dt)

    def _preroll_and_start(self, tick) -> None:
        """IDLE: ticks until the daemon has a pose and every node's feedback, then trajectory + start."""
        ok = False
        max_ticks = int(max(self.o.preroll_s, 3.0) * self.build.rate_hz) + 200
        min_ticks = int(self.o.preroll_s * self.build.rate_hz)
        for i in range(max_ticks):
            tick()
            r = self.daemon.reading
            if i >= min_ticks and self.daemon.w is not None and r is not None and np.isfinite(r.phi).all() \
                    and not self.daemon.faults:
                ok = True
                break
        if not ok:
            raise HilError(f"daemon not ready after {max_ticks} ticks: state {self.daemon.state}, "
                           f"faults {self.daemon.faults}, pose {'yes' if self.daemon.w is not None else 'no'}")
        self._reply_traj = self._command("trajectory", self.sc.trajectory)
        tick()
        self._reply_start = self._command("start", b"")
        tick()  # the start is applied in this tick
        if self.daemon.state != "RUNNING":
            raise HilError(f"daemon did not start: trajectory reply {self._reply_traj}, start reply {self._reply_start}, "
                           f"state {self.daemon.state}, faults {self.daemon.faults}")
        self.t_start = getattr(self.daemon, "t_start", None)
        if self.t_start is None:
            self.t_start = self.clock.now() - self.dt
        self._freeze_obstacles(False)
        self._w_start = self.plant.w()
        # drop what was recorded before the start
        for v in self._rec.values():
            v.clear()

    def _run_lockstep(self) -> None:
        self._connect_mocap()
        self._preroll_and_start(self._lockstep_tick)
        steps = int(round(self.duration / self.dt))
        wall0 = time.monotonic()
        for _ in range(steps):
            self._lockstep_tick()
            self._progress()
            if self.o.soak:
                self._soak_sample(wall0)
        self._progress(final=True)

    # ------------------------------------------------------------------ real time
    def _run_realtime(self) -> None:
        stop = threading.Event()
        errors: list = []

        def nodes_main():
            try:
                while not stop.is_set():
                    if self.nodes.wait_sync(self.clock.now, timeout=0.1):
                        now = self.clock.now()
                        if self.t_start is not None:
                            self.tau = now - self.t_start
                            self.faults.update(self.tau, now)
                            with self._lock:
                                self._record(now, self._state_docs[-1] if self._state_docs else None)
                        # drain what is left (commands of the next tick arrive after the next SYNC anyway)
                        self.nodes.pump(now)
            except Exception as e:  # pragma: no cover - reported
                errors.append(e)

        def mocap_main():
            period = 1.0 / self.sc.mocap.rate_hz
            nxt = time.monotonic()
            try:
                while not stop.is_set():
                    now = self.clock.now()
                    with self._lock:
                        self.mocap.update(now)
                    nxt += period
                    dt = nxt - time.monotonic()
                    if dt > 0:
                        time.sleep(dt)
                    else:
                        nxt = time.monotonic()
            except Exception as e:  # pragma: no cover
                errors.append(e)

        threads = [threading.Thread(target=nodes_main, name="hil-nodes", daemon=True),
                   threading.Thread(target=mocap_main, name="hil-mocap", daemon=True)]
        dthread = threading.Thread(target=lambda: self.daemon.run(), name="amrd-loop", daemon=True)
        for t in threads:
            t.start()
        dthread.start()
        try:
            # wait for the daemon to be ready (pose + feedback, no faults), bounded
            end = time.monotonic() + 10.0
            while time.monotonic() < end:
                r = self.daemon.reading
                if self.daemon.w is not None and r is not None and np.isfinite(r.phi).all() and not self.daemon.faults:
                    break
                time.sleep(0.02)
            time.sleep(self.o.preroll_s)
            self._reply_traj = self._command("trajectory", self.sc.trajectory)
            self._reply_start = self._command("start", b"")
            if self.daemon.state != "RUNNING":
                raise HilError(f"daemon did not start: {self._reply_traj} {self._reply_start} state {self.daemon.state} "
                               f"faults {self.daemon.faults}")
            self.t_start = getattr(self.daemon, "t_start", None) or self.clock.now()
            with self._lock:
                self._freeze_obstacles(False)
                self._w_start = self.plant.w()
                for v in self._rec.values():
                    v.clear()
                self._state_docs.clear()
            self.daemon.loop.lateness.clear() if hasattr(self.daemon, "loop") else None
            ct = Cyclictest(self.duration, int(round(self.dt * 1e6))) if self.o.cyclictest else None
            if ct:
                ct.start()
            self._cyclictest = ct
            wall0 = time.monotonic()
            end = wall0 + self.duration
            while time.monotonic() < end and not errors:
                time.sleep(0.1)
                self._progress()
                if self.o.soak:
                    self._soak_sample(wall0)
            self._progress(final=True)
            self._cyclictest_result = ct.stop() if ct else None
        finally:
            self.daemon.request_shutdown()
            dthread.join(timeout=5.0)
            stop.set()
            for t in threads:
                t.join(timeout=5.0)
        if errors:
            raise errors[0]

    def _soak_sample(self, wall0: float) -> None:
        t = time.monotonic() - wall0
        if not self.rss or t - self.rss[-1][0] >= self.o.rss_every_s:
            self.rss.append((t, _rss_kb()))
        self._soak_recover(t)

    def _soak_recover(self, t: float) -> None:
        """Soak: a guard or fault that takes the daemon out of RUNNING is recorded (time, state, reason),
        then the operator's recovery is replayed — reset, trajectory, start — so that one trip does not end
        the soak. Every trip is reported in `recoveries`; the daemon itself is unchanged."""
        d = self.daemon
        rec = self.__dict__.setdefault("recoveries", [])
        if self.o.clock == "lockstep":
            # commands queue and apply at the next tick(): issue them once, judge on the next sample
            if rec and rec[-1].get("recovered") is None:
                rec[-1]["recovered"] = d.state == "RUNNING"
            if d.state == "RUNNING" or len(rec) >= 1000:
                return
            rec.append({"t_s": round(self.clock.now() - (self.t_start or 0.0), 3), "state": d.state,
                        "reason": d.fault_reason or d.stop_reason, "faults": list(d.faults), "recovered": None})
            for verb, body in (("reset", b""), ("trajectory", self.sc.trajectory), ("start", b"")):
                self._command(verb, body)
            return
        if d.state == "RUNNING" or len(rec) >= 1000:
            return
        entry = {"t_s": round(t, 3), "state": d.state, "reason": d.fault_reason or d.stop_reason,
                 "faults": list(d.faults)}
        time.sleep(0.2)
        replies = [self._command("reset"), self._command("trajectory", self.sc.trajectory), self._command("start")]
        deadline = time.monotonic() + 2.0
        while d.state != "RUNNING" and time.monotonic() < deadline:
            time.sleep(0.05)
            if d.state == "IDLE":
                replies.append(self._command("start"))
        entry["recovered"] = d.state == "RUNNING"
        if not entry["recovered"]:
            entry["replies"] = replies
        rec.append(entry)

    # ------------------------------------------------------------------ run
    def run(self) -> dict:
        wall0 = time.monotonic()
        self._cyclictest = None
        self._cyclictest_result = None
        self._setup()
        try:
            if self.o.clock == "lockstep":
                self._run_lockstep()
            else:
                self._run_realtime()
            self.metrics = self._metrics(time.monotonic() - wall0)
        finally:
            self._teardown()
        if self.o.report_dir:
            from .report import write_report

            self.metrics["report"] = write_report(self, self.o.report_dir)
        return self.metrics

    # ------------------------------------------------------------------ metrics
    def _metrics(self, wall: float) -> dict:
        d = self.daemon
        st = d.stats
        b = self.build
        n = b.n
        r = {k: (np.asarray(v) if k not in ("state", "obstacles") else v) for k, v in self._rec.items()}
        self.series = r
        running = np.array([s == "RUNNING" for s in r["state"]], dtype=bool)
        m: dict = {"scenario": self.sc.name, "build": b.name, "controller": b.controller, "clock": self.o.clock,
                   "bus": self.o.bus, "seed": self.seed, "duration_s": self.duration}
        T = len(r["t"])
        if T:
            t = r["t"]
            ref = _reference(self.sc, self._w_start)
            wd = np.array([ref(float(x))[0] for x in t])
            err = np.hypot(*(r["w_true"][:, :2] - wd[:, :2]).T)
            e_run = err[running] if running.any() else err
            clear = r["clearance"]
            coll = clear < 0
            m["collisions"] = int(np.count_nonzero(coll[1:] & ~coll[:-1]) + (1 if coll[0] else 0))
            m["collision_ticks"] = int(coll.sum())
            m["clearance_min_m"] = float(clear.min())
            m["d_min_m"] = float(r["dmin_true"].min())
            # from the first switching time t_1 = dT on: the distance the mode selection is responsible for
            after = t >= b.dT - 1e-9
            m["d_min_after_m"] = float(r["dmin_true"][after].min()) if after.any() else math.inf
            m["head_error_rms_m"] = float(np.sqrt(np.mean(e_run ** 2)))
            m["head_error_max_m"] = float(e_run.max())
            marg = r["margin"][running] if running.any() else r["margin"]
            m["stability_violations"] = int(np.count_nonzero(marg <= 0.0))
            m["stability_margin_min_m"] = float(marg.min()) if marg.size else math.inf
            u = r["u"]
            both = running[1:] & running[:-1]
            du = np.abs(np.diff(u, axis=0))[both] if T > 1 else np.zeros((0, u.shape[1]))
            m["max_jump_phi_dot"] = float(du[:, :n].max()) if du.size else 0.0
            m["max_jump_rho_dot"] = float(du[:, n:].max()) if du.size and b.n_w else 0.0
            m["max_abs_phi_dot"] = float(np.abs(u[running, :n]).max()) if running.any() else 0.0
            modes = np.asarray(r["mode"])
            m["mode_switches_seen"] = int(np.count_nonzero(np.diff(modes) != 0)) if T > 1 else 0
            m["running_ticks"] = int(running.sum())
            m["lifted_axes_max"] = int(r["lifted_true"].sum(axis=1).max())
            win = transition_mask(t, r["lifted"], r["in_transition"], self.plant.pitch_transition_s)
            sp = split_slip(r["slip_lat"], r["slip_travel"], r["slip_vmax"], win, self.dt)
            m["slip_transition"], m["slip_steady"] = sp["transition"], sp["steady"]
        elif getattr(self, "_soak", None):
            s = self._soak
            m.update(collisions=s["collisions"], collisions_not_running=s.get("collisions_not_running", 0),
                     recoveries=list(getattr(self, "recoveries", [])),
                     clearance_min_m=s["clearance_min"], stability_violations=s["violations"],
                     stability_margin_min_m=s["margin_min"], head_error_max_m=s["err_max"])
        m["contacts_physical"] = int(self.plant.contacts)
        m["mode_switches"] = int(st.get("counters", {}).get("mode_switches", m.get("mode_switches_seen", 0)))
        m["ticks"] = int(st["ticks"])
        m["overruns"] = int(st["overruns"])
        m["skipped"] = int(st.get("skipped", 0))
        m["lateness_us"] = {k: float(st["lateness_us"].get(k, 0.0)) for k in ("p50", "p99", "max")}
        m["tick_us"] = {k: float(st["tick_us"].get(k, 0.0)) for k in ("p50", "p99", "max")}
        m["pose_to_can_us"] = {k: float(st["pose_to_can_us"].get(k, 0.0)) for k in ("p50", "p99")}
        if self.o.clock == "realtime":
            if self._cyclictest_result:
                m["cyclictest_us"] = {k: self._cyclictest_result[k] for k in ("p50", "p99", "max")}
                m["cyclictest"] = self._cyclictest_result
            elif self._cyclictest is not None and self._cyclictest.error:
                m["cyclictest_error"] = self._cyclictest.error
        m["final_state"] = d.state
        m["daemon_faults"] = list(d.faults)
        m["stop_reason"] = getattr(d, "stop_reason", "")
        m["fault_reason"] = getattr(d, "fault_reason", "")
        m["daemon_counters"] = {k: v for k, v in sorted(st.get("counters", {}).items())}
        m["can_counters"] = dict(d.reading.counters) if d.reading is not None else {}
        c = self.nodes.counters
        m["frames"] = {"nodes_rx": c.rx, "nodes_tx": c.tx, "rx_dropped": c.rx_dropped, "tx_dropped": c.tx_dropped,
                       "syncs": c.syncs, "error_frames_sent": c.error_frames_sent,
                       "command_gaps": int(sum(nd.stats.gaps for nd in self.nodes.nodes)),
                       "node_timeouts": int(sum(nd.stats.timeouts for nd in self.nodes.nodes))}
        m["node_states"] = [s.name for s in self.nodes.states()]
        m["slip"] = {k: float(v) for k, v in self.plant.slip_summary().items()}
        m["faults_injected"] = [list(x) for x in self.faults.log]
        m["events"] = _event_counts(d)
        m["mocap"] = {"sampled": self.mocap.sampled, "published": self.mocap.published, "dropped": self.mocap.dropped}
        m["ack_timeouts"] = self.ack_timeouts
        m["wall_s"] = wall
        m["realtime_factor"] = (self.duration / wall) if wall > 0 else 0.0
        m["replies"] = {"trajectory": getattr(self, "_reply_traj", None), "start": getattr(self, "_reply_start", None)}
        if self.rss:
            m["rss_kb"] = {"start": self.rss[0][1], "end": self.rss[-1][1], "growth": self.rss[-1][1] - self.rss[0][1],
                           "samples": len(self.rss)}
        return m


def _event_counts(d) -> dict:
    out: dict = {}
    for e in list(getattr(d, "events", [])):
        k = e.get("kind", "?")
        out[k] = out.get(k, 0) + 1
    return out


def run(scenario: str | Scenario = "paper", **kw) -> dict:
    """Convenience: HilRun(scenario, RunOptions(**kw)).run()."""
    return HilRun(scenario, RunOptions(**kw)).run()
