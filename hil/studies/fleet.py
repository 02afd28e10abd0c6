"""`amr-hil fleet`: N simulated robots behind one zenoh router, on loopback (docs/fleet.md).

Each robot is one real-time HIL run (`hil.run.runner.HilRun`: its own daemon, plant, virtual nodes on a CAN
channel of its own, mocap) under its own name amr1..amrN, in a process of its own (default, as a robot has its
own computer) or in a thread of this one (`robot_process=False`; `hil.studies.fleet_robot`). Its daemon is a zenoh peer that listens on a
loopback port of its own (the local mocap link: the mocap's session connects there directly) and connects
to the router. A control-room session, a zenoh client of the router only, watches every robot as amrctl
does (telemetry, events, liveliness) and measures command round trips through the router.

Figures (`Fleet.run()` -> dict, `--json`): per robot the run's own (collisions, head error, lateness,
final state), the telemetry the room received against the sequence numbers the daemon sent, round trips of
`status` (answered in zenoh's callback) and of `start` while RUNNING (applied by the loop at its next tick,
"already running": no effect on the motion), the daemon loop thread's CPU and the robot's process's CPU; for
the fleet the router's telemetry rate (samples of amr/*/state it routed), its CPU, the HIL's CPU per robot and
the control room's (this process's) CPU.

`outage=(t, d)`: the router (ours, a subprocess) is killed by its pid t s after every robot is RUNNING and
started again d s later on the same port; the figures then say what each robot did meanwhile (state, ticks,
its router_lost / router_connected events, when the room heard from it again).
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from amrd import payloads

from hil.studies.fleet_robot import ProcessRobot, ThreadRobot, proc_cpu_s, tree_cpu_s
from hil.run.options import HilError
from hil.procs.router import RouterProcess
from amrd.io.zenoh.config import make_config

START_TIMEOUT_S = 30.0  # every robot RUNNING, from the moment all of them are up
JOIN_MARGIN_S = 30.0
SNAPSHOTS_TIMEOUT_S = 8.0  # every robot's snapshot (a robot process answers within its Child timeout, 5 s)
WINDOW_END_MARGIN_S = 1.0  # the window ends this long before the first robot's motion (its last snapshot in time)
TELEMETRY_TAIL = 20  # the last telemetry documents (1 s at 20 Hz) not counted at the window's end: still on their way


@dataclass
class FleetOptions:
    robots: int = 3
    scenario: str = "paper"
    duration: float = 6.0
    seed: int | None = None
    controller: str | None = None
    router: str | None = None  # an existing router (zenohd) to use; None: start our own
    acl_file: str | None = None  # our router's access control (JSON5, e.g. systemd/zenoh-robot.json5)
    daemon_auth: tuple[str, str] | None = None  # (user, password) of the daemons on a router with access control
    room_auth: tuple[str, str] | None = None  # (user, password) of the control room
    outage: tuple[float, float] | None = None  # (kill at t s after all RUNNING, restart d s later)
    probe_hz: float = 4.0  # command round trips per robot per second
    telemetry_hz: float = 20.0  # the daemons' telemetry rate (the shipped builds'; a single HIL run: every tick)
    daemon_mode: str = "peer"  # peer: local mocap link; client: the mocap's poses come through the router too
    name_prefix: str = "amr"
    build_changes: dict = field(default_factory=dict)
    robot_process: bool = True  # each robot's HIL in a process of its own; False: every robot in this process
    rate_hz: float | None = None  # the daemons' control rate (control.rate_hz); None: the scenario build's


def _pct(xs, q) -> float | None:
    return float(np.percentile(xs, q)) if len(xs) else None


class FleetOptionError(ValueError):
    """Fleet options that cannot run (one line naming the option)."""


class Room:
    """The control room: a zenoh client of the router; telemetry seqs, events and liveliness per robot."""

    def __init__(self, endpoint: str, auth=None):
        import zenoh


        user, pw = auth if auth else (None, None)
        self.session = zenoh.open(make_config(mode="client", connect=[endpoint], user=user, password=pw,
                                              reconnect_max_s=0.5))
        self.lock = threading.Lock()
        self.seqs: dict[str, list[int]] = {}
        self.last_rx: dict[str, float] = {}
        self.events: dict[str, list[dict]] = {}
        self.alive: dict[str, bool] = {}
        self._ents = [self.session.declare_subscriber("amr/*/state", self._on_state),
                      self.session.declare_subscriber("amr/*/event", self._on_event),
                      self.session.liveliness().declare_subscriber("amr/*/alive", self._on_alive, history=True)]

    @staticmethod
    def _robot(key) -> str:
        parts = str(key).split("/")
        return parts[1] if len(parts) > 1 else "?"

    def _on_state(self, sample) -> None:
        r = self._robot(sample.key_expr)
        try:
            seq = int(payloads.loads(sample.payload.to_bytes(), "state").get("seq", 0))
        except Exception:
            return
        with self.lock:
            self.seqs.setdefault(r, []).append(seq)
            self.last_rx[r] = time.monotonic()

    def _on_event(self, sample) -> None:
        r = self._robot(sample.key_expr)
        try:
            doc = payloads.loads(sample.payload.to_bytes(), "event")
        except Exception:
            return
        with self.lock:
            self.events.setdefault(r, []).append({**doc, "rx": time.monotonic()})

    def _on_alive(self, sample) -> None:
        import zenoh

        with self.lock:
            self.alive[self._robot(sample.key_expr)] = sample.kind == zenoh.SampleKind.PUT

    def query(self, robot: str, verb: str, timeout: float = 1.0) -> tuple[float | None, dict | None]:
        """(round trip s, reply document) of amr/R/cmd/verb through the router; (None, None) without a reply."""
        t0 = time.perf_counter()
        try:
            for rep in self.session.get(f"amr/{robot}/cmd/{verb}", timeout=timeout):
                if rep.ok is not None:
                    return time.perf_counter() - t0, payloads.loads(rep.ok.payload.to_bytes(), "reply")
        except Exception:
            pass
        return None, None

    def list_alive(self, timeout: float = 1.0) -> list[str]:
        out = []
        for rep in self.session.liveliness().get("amr/*/alive", timeout=timeout):
            if rep.ok is not None:
                out.append(self._robot(rep.ok.key_expr))
        return sorted(out)

    def close(self) -> None:
        for e in self._ents:
            try:
                e.undeclare()
            except Exception:
                pass
        self.session.close()


class Fleet:
    def __init__(self, opts: FleetOptions):
        if not 1 <= opts.robots <= 64:
            raise FleetOptionError(f"--robots: got {opts.robots}, expected 1..64")
        if opts.duration <= 0:
            raise FleetOptionError(f"--duration: got {opts.duration:g}, expected seconds > 0")
        if opts.daemon_mode not in ("peer", "client"):
            raise FleetOptionError(f"daemon mode: got {opts.daemon_mode!r}, expected peer or client")
        if opts.outage is not None:
            t, d = opts.outage
            if opts.router is not None:
                raise FleetOptionError("--router-outage needs the HIL's own router (it kills it): drop --router")
            if not (0 < t and 0 < d and t + d < opts.duration):
                raise FleetOptionError(f"--router-outage {t:g}:{d:g}: expected T > 0, D > 0 and T + D < --duration "
                               f"{opts.duration:g} (the robots must still run when the router is back)")
        if opts.rate_hz is not None and not 1.0 <= opts.rate_hz <= 1000.0:
            raise FleetOptionError(f"--rate: got {opts.rate_hz:g}, expected a control rate of 1..1000 Hz")
        self.o = opts
        self.build = self._checked_build()  # the scenario and the build changes, validated before any robot starts
        self.names = [f"{opts.name_prefix}{i + 1}" for i in range(opts.robots)]
        self.router: RouterProcess | None = None
        self.room: Room | None = None
        self.robots: list = []
        self.results: list = [None] * opts.robots
        self.errors: list = [None] * opts.robots
        self.rtt: dict[str, dict[str, list[float]]] = {n: {"status": [], "start": []} for n in self.names}
        self.no_reply: dict[str, int] = {n: 0 for n in self.names}
        self.outage_log: dict = {}
        self.started_at: float | None = None  # every robot RUNNING
        self.router_endpoint = opts.router
        self.not_started: list[str] = []  # robots that were not RUNNING when the measurement began

    def _changes(self, name: str) -> dict:
        o = self.o
        changes = {k: dict(v) if isinstance(v, dict) else v for k, v in o.build_changes.items()}
        changes["zenoh"] = {"telemetry_hz": o.telemetry_hz, **changes.get("zenoh", {}), "robot": name}
        if o.rate_hz is not None:
            changes["control"] = {**changes.get("control", {}), "rate_hz": float(o.rate_hz)}
        return changes

    def _checked_build(self):
        """The first robot's prepared build (ConfigError: one line naming the scenario or the key)."""
        from hil.run.options import RunOptions, prepared_build
        from hil.run.scenario import load_scenario

        sc = load_scenario(self.o.scenario)
        return prepared_build(sc, RunOptions(clock="realtime", controller=self.o.controller,
                                             build_changes=self._changes(f"{self.o.name_prefix}1")))

    # ------------------------------------------------------------ the run
    def run(self) -> dict:
        o = self.o
        try:
            if self.router_endpoint is None:
                self.router = RouterProcess(acl_file=o.acl_file).start()
                self.router_endpoint = self.router.endpoint
            self.room = Room(self.router_endpoint, o.room_auth)
            kind = ProcessRobot if o.robot_process else ThreadRobot
            self.robots = [kind(o.scenario, self._robot_options(i, name)) for i, name in enumerate(self.names)]
            self._start_all()
            try:
                self._wait_all_running()
                self.announce(self.banner())
                window = self._measure()
            finally:  # the runs end on their own (bounded by their duration); never leave them behind
                deadline = time.monotonic() + o.duration + START_TIMEOUT_S + JOIN_MARGIN_S
                for i, r in enumerate(self.robots):
                    m, err = r.finish(timeout=deadline - time.monotonic())
                    self.results[i] = m
                    self.errors[i] = self.errors[i] or err
            return self._report(window)
        finally:
            for r in self.robots:
                r.close()
            if self.room is not None:
                self.room.close()
            if self.router is not None:
                self.router.stop()

    announce = staticmethod(lambda lines: None)  # the shell prints the banner (amr-hil fleet)

    def banner(self) -> list[str]:
        """Where the control room connects while the robots run: the router's endpoint and amrctl's flags."""
        user = f" --user {self.o.room_auth[0]} --password-file FILE" if self.o.room_auth else ""
        ctl = f"amrctl -e {self.router_endpoint} --no-multicast-scouting{user}"
        return [f"amr-hil fleet: {len(self.names)} robots ({', '.join(self.names)}) behind the router "
                f"{self.router_endpoint}",
                f"amr-hil fleet: try: {ctl} list ; {ctl} monitor --all ; {ctl} -r {self.names[0]} status"]

    def _robot_options(self, i: int, name: str) -> dict:
        o = self.o
        user, pw = o.daemon_auth if o.daemon_auth else (None, None)
        return {"name": name, "rate_hz": o.rate_hz, "duration": o.duration, "seed": None if o.seed is None else o.seed + i,
                "controller": o.controller, "build_changes": self._changes(name), "zenoh_connect": [self.router_endpoint],
                "zenoh_user": user, "zenoh_password": pw, "zenoh_mode": o.daemon_mode}

    def _start_all(self) -> None:
        """Make every robot at once (a process's imports take seconds), then begin them together; a robot that
        fails is reported, the others run."""
        def start(i: int) -> None:
            try:
                self.robots[i].start()
            except BaseException as e:
                self.errors[i] = f"{type(e).__name__}: {e}"

        threads = [threading.Thread(target=start, args=(i,), name=f"fleet-start-{n}", daemon=True)
                   for i, n in enumerate(self.names)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + START_TIMEOUT_S + 120.0
        for t in threads:
            t.join(timeout=max(0.1, deadline - time.monotonic()))
        failed = [i for i, r in enumerate(self.robots) if self.errors[i] is not None]
        if len(failed) == len(self.robots):
            raise HilError(f"no robot of the fleet started: {self.errors[failed[0]]}")
        for i, r in enumerate(self.robots):  # every robot is made: the runs begin together (their rigs open)
            if self.errors[i] is None:
                try:
                    r.begin()
                except HilError as e:
                    self.errors[i] = str(e)
        self._wait_every("opened")  # every rig open: no daemon runs while another robot still opens its rig
        for r in self.robots:
            r.loops()
        self._wait_every("ready")  # every daemon with poses and feedback
        for r in self.robots:  # the motions start at one moment (those not ready yet start when they are)
            r.go()

    def _wait_every(self, key: str) -> None:
        """Until every robot's snapshot says `key` (or the robot failed), at most START_TIMEOUT_S."""
        end = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < end:
            snaps = self._snaps()
            if all(s.get(key) or e is not None for s, e in zip(snaps.values(), self.errors)):
                return
            time.sleep(0.1)

    def _snaps(self, cpu: bool = False) -> dict[str, dict]:
        """Every robot's snapshot, asked of all at once (each robot process answers between its own ticks)."""
        got: list = [None] * len(self.robots)

        def one(i: int) -> None:
            got[i] = self.robots[i].snapshot(cpu)

        threads = [threading.Thread(target=one, args=(i,), daemon=True) for i in range(len(self.robots))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=SNAPSHOTS_TIMEOUT_S)
        out = {}
        for i, (n, s) in enumerate(zip(self.names, got)):
            s = s or {"state": "no answer", "opened": False, "ready": False, "ticks": 0, "t_start": None, "seq": 0, "loop_cpu_s": None,
                      "cpu_s": None, "counters": {}, "link_events": [], "error": None}
            if s.get("error") and self.errors[i] is None:
                self.errors[i] = s["error"]
            out[n] = s
        return out

    def _wait_all_running(self) -> None:
        end = time.monotonic() + START_TIMEOUT_S
        states: dict = {}
        while time.monotonic() < end:
            snaps = self._snaps()
            states = {n: s["state"] for n, s in snaps.items()}
            if all(st == "RUNNING" for st in states.values()):
                self.started_at = time.monotonic()
                return
            if all(s["t_start"] is not None or e is not None for s, e in zip(snaps.values(), self.errors)):
                break  # every robot started (some already stopped again) or failed: none is still to come
            time.sleep(0.1)
        self.not_started = [n for n, st in states.items() if st != "RUNNING"]
        if len(self.not_started) < len(self.names):  # measure the robots that run; the report names the others
            self.started_at = time.monotonic()
            return
        raise HilError(f"the fleet did not start within {START_TIMEOUT_S:g} s: {states}; errors "
                       f"{[e for e in self.errors if e] or self._fault_reasons()}")

    def _fault_reasons(self) -> list[str]:
        return sorted({s.get("fault_reason") for s in self._snaps().values() if s.get("fault_reason")})

    def _snapshot(self) -> dict:
        rs = None
        if self.router is not None and self.router.running:
            try:
                rs = self.router.stats()
            except Exception:
                rs = None
        router = {self.router.pid} if self.router is not None and self.router.pid else set()
        robots = {r.pid for r in self.robots if getattr(r, "pid", None)}
        # this process: the room, and in one process every robot's HIL; with the selection workers it started
        return {"t": time.monotonic(), "load": (_load_avg() or [None])[0],
                "proc_cpu": tree_cpu_s(os.getpid(), exclude=router | robots),
                "robots": self._snaps(cpu=True),
                "router_cpu": proc_cpu_s(f"/proc/{self.router.pid}/stat") if self.router and self.router.pid else 0.0,
                "router": rs}

    def _measure(self) -> dict:
        """Probe round trips until the motion ends (the first robot's duration), with the outage if asked."""
        o = self.o
        a = self._snapshot()
        # the window ends before the first robot's motion does (the robots started one after the other)
        starts = [s["t_start"] for s in a["robots"].values() if s.get("t_start") is not None]
        end = (min(starts) if starts else time.monotonic()) + o.duration - WINDOW_END_MARGIN_S
        period = 1.0 / o.probe_hz
        kill_at = restart_at = None
        if o.outage is not None:
            kill_at = self.started_at + o.outage[0]
            restart_at = kill_at + o.outage[1]
        k = 0
        nxt = time.monotonic()
        while time.monotonic() < end and k < 100000:
            k += 1
            now = time.monotonic()
            if kill_at is not None and now >= kill_at and "killed_at" not in self.outage_log:
                self._kill_router()
            if restart_at is not None and now >= restart_at and "restarted_at" not in self.outage_log:
                self._restart_router()
            if now >= nxt:
                nxt += period
                down = "killed_at" in self.outage_log and "restarted_at" not in self.outage_log
                for n in self.names:
                    if down:
                        continue
                    dt, rep = self.room.query(n, "status", timeout=0.5)
                    if dt is None:
                        self.no_reply[n] += 1
                        continue
                    self.rtt[n]["status"].append(dt)
                    if (rep.get("result") or {}).get("state") != "RUNNING":
                        continue  # `start` only as a no-op ("already running"): never restart a stopped robot
                    dt, rep = self.room.query(n, "start", timeout=0.5)
                    if dt is None:
                        self.no_reply[n] += 1
                    else:
                        self.rtt[n]["start"].append(dt)
            time.sleep(0.01)
        time.sleep(0.2)  # what the daemons sent up to the snapshot below has reached the room
        b = self._snapshot()
        for s in b["robots"].values():  # counted up to TELEMETRY_TAIL documents before the end
            s["seq"] = max(0, s["seq"] - TELEMETRY_TAIL)
        return {"a": a, "b": b}

    def _kill_router(self) -> None:
        log = self.outage_log
        log["killed_at"] = time.monotonic()
        log["router_pid_killed"] = self.router.pid
        log["before"] = {n: {"state": s["state"], "ticks": s["ticks"]} for n, s in self._snaps().items()}
        self.router.kill()

    def _restart_router(self) -> None:
        log = self.outage_log
        log["during"] = {n: {"state": s["state"], "ticks": s["ticks"],
                             "router_lost": s["counters"].get("router_lost", 0)} for n, s in self._snaps().items()}
        log["restart_spawned_at"] = time.monotonic()
        self.router.start()
        log["restarted_at"] = time.monotonic()
        log["router_pid"] = self.router.pid

    def _reconnected_s(self, snap: dict) -> float | None:
        """Seconds from the router's restart (its process spawned) to this daemon's router_connected (None: no
        outage, or no reconnection yet)."""
        at = self.outage_log.get("restart_spawned_at")
        if at is None:
            return None
        back = [e["mono"] for e in snap.get("link_events", []) if e.get("kind") == "router_connected"]
        return (back[-1] - at) if back else None

    # ------------------------------------------------------------ figures
    def _report(self, w: dict) -> dict:
        a, b = w["a"], w["b"]
        el = max(1e-9, b["t"] - a["t"])
        n = len(self.names)

        def pct(x0, x1):
            return 100.0 * (x1 - x0) / el if x0 is not None and x1 is not None else None

        robots = []
        for i, name in enumerate(self.names):
            m = self.results[i] or {}
            sa, sb = a["robots"][name], b["robots"][name]
            lo, hi = sa["seq"], sb["seq"]
            sent = hi - lo
            with self.room.lock:
                got = len({s for s in self.room.seqs.get(name, []) if lo < s <= hi})
            st, sr = self.rtt[name]["status"], self.rtt[name]["start"]
            c = sb.get("counters") or {}
            evs = self.room.events.get(name, [])
            row = {
                "robot": name, "pid": getattr(self.robots[i], "pid", None), "error": self.errors[i],
                "final_state": m.get("final_state"), "collisions": m.get("collisions"),
                "head_error_rms_m": m.get("head_error_rms_m"), "head_error_max_m": m.get("head_error_max_m"),
                "lateness_us": m.get("lateness_us"), "overruns": m.get("overruns"), "ticks": m.get("ticks"),
                "stop_reason": m.get("stop_reason"), "fault_reason": m.get("fault_reason"),
                # every trip out of RUNNING with its cause (host_stall: a witness saw the host stall in its window)
                "trips": [{k: t.get(k) for k in ("t", "reason", "cause", "witness", "stall_ms")}
                          for t in (m.get("trips") or [])],
                "telemetry_sent": sent, "telemetry_received": got,
                "telemetry_loss": (1.0 - got / sent) if sent > 0 else None,
                "rtt_status_ms": {"p50": _ms(_pct(st, 50)), "p99": _ms(_pct(st, 99)), "n": len(st)},
                "rtt_start_ms": {"p50": _ms(_pct(sr, 50)), "p99": _ms(_pct(sr, 99)), "n": len(sr)},
                "no_reply": self.no_reply[name],
                "loop_cpu_pct": pct(sa.get("loop_cpu_s"), sb.get("loop_cpu_s")),
                "cpu_pct": pct(sa.get("cpu_s"), sb.get("cpu_s")),  # the robot's process (None: in a thread)
                "reconnected_s": self._reconnected_s(sb),
                "router_lost": c.get("router_lost", 0), "router_reconnects": c.get("router_reconnects", 0),
                "room_events": sorted({e.get("kind", "?") for e in evs}),
                "room_last_rx_s": (self.room.last_rx[name] - self.started_at) if name in self.room.last_rx else None,
            }
            robots.append(row)
        parent = pct(a["proc_cpu"], b["proc_cpu"])
        if self.o.robot_process:
            per = [r["cpu_pct"] for r in robots if r["cpu_pct"] is not None]
            hil_per_robot = sum(per) / len(per) if per else None
        else:
            hil_per_robot = parent / n
        out = {"robots_n": n, "scenario": self.o.scenario, "duration_s": self.o.duration,
               "robot_process": self.o.robot_process,
               "rate_hz": self.build.rate_hz, "telemetry_hz": self.o.telemetry_hz,
               "router": self.router_endpoint, "router_own": self.router is not None, "window_s": el,
               "not_started": list(self.not_started),
               # the motions' start times: together through the start gate (a robot's loop ticks meanwhile)
               "start_spread_s": (max(starts) - min(starts)) if (starts := [s["t_start"] for s in b["robots"].values()
                                                                         if s.get("t_start") is not None]) else None,
               "hil_cpu_pct_per_robot": hil_per_robot,
               "room_cpu_pct": parent if self.o.robot_process else None,
               "router_cpu_pct": pct(a["router_cpu"], b["router_cpu"]) if self.o.outage is None else None,
               "load_avg": _load_avg(), "load_1min_at_start": a["load"],
               "robots": robots}
        ra, rb = a.get("router"), b.get("router")
        if ra and rb and rb.get("zid") == ra.get("zid"):
            out["router_telemetry_per_s"] = (rb["samples"] - ra["samples"]) / max(1e-9, rb["elapsed_s"] - ra["elapsed_s"])
        else:
            out["router_telemetry_per_s"] = None  # not our router, or restarted during the window
        if self.outage_log:
            lg = dict(self.outage_log)
            t0 = self.started_at
            out["outage"] = {"killed_at_s": lg["killed_at"] - t0,
                             "restart_spawned_at_s": lg.get("restart_spawned_at", t0) - t0,
                             "router_ready_at_s": lg.get("restarted_at", t0) - t0,
                             "router_pid_killed": lg.get("router_pid_killed"), "before": lg.get("before"),
                             "during": lg.get("during")}
        return out


def _load_avg() -> list[float] | None:
    """The host's 1, 5 and 15 min load averages at the end of the window (the figures depend on them)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None

def _ms(x):
    return None if x is None else 1e3 * x
