"""The daemon: a fixed-rate read -> update -> write loop with a state machine and safety guards.

    from amrd.runtime.daemon import Daemon
    d = Daemon(build, clock=None, can_bus=None, zenoh_config=None, notify=None)
    d.open(); d.tick(); d.run(max_ticks=None, until=None); d.request_shutdown(); d.close()
    d.handle_command(verb, payload_bytes) -> reply bytes
    d.state (str), d.stats (dict), d.pose_seq (int | None)

Arguments: `build` a validated Build; `clock` MonotonicClock (default) or SteppedClock;
`can_bus` an open python-can BusABC (else opened from build `can`); `zenoh_config` a zenoh.Config
(else from build `zenoh`); `notify` an sd_notify-like object (amrd.io.sdnotify.SdNotifier; None =
no notifications). Additions (keyword-only): `wall_clock=` the UNIX-time source the pose stamps are
judged against (default `SystemWallClock`; lock-step runs pass `TiedWallClock(clock)`, tests a
`SteppedClock` at a UNIX time); `bus_port=` / `net_port=` inject any object with the
`amrd.runtime.ports` BusPort / NetPort interface instead (mocks, or `NullNet` for in-process use
without zenoh); `can_trace=` overrides `can.trace`. The default links are built in
`amrd.io.links` (the runtime itself never imports zenoh or python-can).

Also available: `d.events` (the last 500 events as dicts), `d.last_telemetry` (the last telemetry
document built), `d.selector_worker` (the worker actually in use), `d.realtime_report`.

Cycle of one tick at clock time `now` (never blocks on the network or on another thread):
  read    CAN feedback (phi, phi_dot, rho, pitch, node states, faults), latest pose sample (checked
          by the pose guard), latest obstacle sample (velocity by VelocityEstimator), queued commands
  update  state machine, pose guard; while RUNNING the supervisor (amrd.control.supervisor.supervise:
          mode switching at t_k = k dT with the selection submitted at t_k - lead, control law, the
          stability / singularity / joint-limit / non-finite guards, rate limits); its events become
          this daemon's events, counters and state transitions (a stop request -> STOPPED)
  write   one Command per node + Sync; telemetry at zenoh.telemetry_hz; watchdog while healthy

States: IDLE (boot; servos disabled) --start--> RUNNING --stop / guard--> STOPPED (enabled, zero
rates, grounded; latched until start or reset) ; any --estop--> ESTOP ; RUNNING/STOPPED --CAN
fault--> FAULT ; ESTOP/FAULT/STOPPED --reset--> IDLE. Commands other than estop/status/config are
refused in ESTOP/FAULT except reset.
"""
from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import replace
from concurrent.futures import Future

import numpy as np

from ..config import Build
from ..control.inputs import wrap
from ..control.obstacles import VelocityEstimator
from ..control import supervisor as sv
from ..control.trajectory import from_spec
from .. import payloads as pl  # the versioned wire documents (pure JSON, no I/O)
from ..model.modes import mode_table
from . import journal, realtime
from .clock import MonotonicClock, SystemWallClock
from .loop import FixedRateLoop, Ring
from .ports import ActuatorCommand, NullNotifier
from .safety import PoseGuard, RateLimit
from .selector import Selector

IDLE, RUNNING, STOPPED, ESTOP, FAULT = "IDLE", "RUNNING", "STOPPED", "ESTOP", "FAULT"
VERBS = pl.COMMAND_VERBS


def _f(x):
    """JSON-safe float (inf/nan -> None)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _fl(a):
    return [_f(x) for x in np.asarray(a, dtype=float).ravel()]


class Daemon:
    def __init__(self, build: Build, clock=None, can_bus=None, zenoh_config=None, notify=None, *,
                 bus_port=None, net_port=None, can_trace: str | None = None, wall_clock=None):
        self.build = build
        self.clock = clock or MonotonicClock()
        self.wall = wall_clock or SystemWallClock()
        self.notify = notify or NullNotifier()
        self.n, self.n_w, self.m = build.n, build.n_w, build.m
        self.period = 1.0 / build.rate_hz
        rt = build.section("realtime")
        self.sup_ctx = sv.Context.from_build(build, table=mode_table(build))  # the guarded controller's constants
        self.table = self.sup_ctx.table
        self.controller = self.sup_ctx.controller
        self.lead = self.sup_ctx.lead
        self.cmd_limits = pl.CommandLimits(speed_max=build.wheel_rate_max * build.r_w, radius_min=2.0 * build.l)
        self.sel_wait = bool(rt["selection_wait"])
        self.sel_wait_timeout = float(rt["selection_wait_timeout_s"])
        self.selector = Selector(build, self.table, self.controller, rt["selection_worker"])
        if bus_port is None or net_port is None:
            from ..io import links  # composition root for the default I/O (lazy: runtime stays I/O-free)

            if bus_port is None:
                bus_port = links.can_link(build, can_bus, trace=can_trace)
            if net_port is None:
                net_port = links.zenoh_link(build, zenoh_config)
        self.bus = bus_port
        self.net = net_port
        saf = build.section("safety")
        self.pose_guard = PoseGuard(saf["max_pose_jump_m"], saf["max_pose_jump_rad"], saf["pose_timeout_s"],
                                    saf["pose_clock_skew_s"])
        self._input_reports = RateLimit(1.0)  # not-fresh pose reports: at most one event per kind per second
        self.vel_est = VelocityEstimator()
        self.loop = FixedRateLoop(self.clock, self.period, self.tick)
        tz = build.section("zenoh")["telemetry_hz"]
        self.telemetry_every = max(1, int(round(build.rate_hz / tz)))
        # state
        self.state = IDLE
        self.stop_reason = ""
        self.fault_reason = ""
        self.faults: list[str] = []
        self.sup = sv.initial_state(self.sup_ctx)  # mode, lifted, k, u, u_scale, w_dot: see the properties
        self.traj_spec = {"type": "hold"}
        self.trajectory = None
        self.t_start = None
        self.t_open = None
        self.w = None
        self.w_stamp = 0.0
        self.pose_seq = None
        self._pose_arrival = 0
        self._pose_fresh_stamp = None  # stamp of a pose not yet used by a CAN write
        self._obs_arrival = 0
        self.obstacles = np.zeros((0, 2))
        self.obstacle_vel = np.zeros((0, 2))
        self._obs_seen = 0.0
        self.reading = None
        self.w_d = np.zeros(3)
        self.s = self.V = self.kappa = 0.0
        self.d_min = math.inf
        self.margin = math.inf
        self._cmdq: collections.deque = collections.deque()
        self._shutdown = threading.Event()
        self._run_thread = None
        self._opened = False
        self._closed = False
        self.ticks = 0
        self.tick_ring = Ring()
        self.pose_to_can = Ring()
        self.sel_last_ms = 0.0
        self.sel_fallback = False
        self.sel_late = 0
        self.sel_count = 0
        self.counters = collections.Counter()
        self.events: collections.deque = collections.deque(maxlen=500)
        self.last_telemetry: dict | None = None
        self._telemetry_seq = 0
        self._wd_next = 0.0
        self._last_net_bad = (0, 0)
        self.realtime_report: list = []
        self._healthy = True

    # ================================================================ lifecycle
    @property
    def selector_worker(self) -> str:
        return self.selector.worker

    # ---- the supervisor's state (amrd.control.supervisor.State), read by status and telemetry
    @property
    def mode(self) -> int:
        return self.sup.mode

    @mode.setter
    def mode(self, i: int) -> None:
        self.sup = replace(self.sup, mode=int(i))

    @property
    def lifted(self) -> np.ndarray:
        return self.sup.lifted

    @lifted.setter
    def lifted(self, v) -> None:
        self.sup = replace(self.sup, lifted=np.asarray(v, dtype=bool))

    @property
    def k(self) -> int:
        return self.sup.k

    @property
    def _submitted(self) -> int:
        return self.sup.submitted

    @property
    def u(self) -> np.ndarray:
        return self.sup.u

    @property
    def u_scale(self) -> float:
        return self.sup.u_scale

    @property
    def w_dot(self) -> np.ndarray:
        return self.sup.w_dot

    def open(self) -> None:
        if self._opened:
            return
        now = self.clock.now()
        self.t_open = now
        self.selector.start()
        if self.selector.degraded_reason:
            self._event("selection_worker", f"selection worker degraded to inline: {self.selector.degraded_reason}")
        self.bus.open(now)
        self.net.open(self._command_entry)
        self.net.publish_config(self._config_doc())
        self._opened = True
        self._event("state", "daemon open: IDLE, servos disabled", {"state": IDLE})

    def request_shutdown(self) -> None:
        """Thread and signal safe: run() returns after the current tick."""
        self._shutdown.set()
        self.loop.request_stop()

    def run(self, max_ticks: int | None = None, until: float | None = None) -> str:
        """The fixed-rate loop on the daemon's clock; returns why it ended ('max_ticks', 'until', 'stopped')."""
        if not self._opened:
            self.open()
        self._run_thread = threading.get_ident()
        self.realtime_report = realtime.apply(self.build.section("realtime")) + list(self.selector.worker_report)
        for r in self.realtime_report:
            if r["requested"] and not r["applied"]:
                self._event("realtime", f"{r['knob']} not applied: {r['detail']}", r)
        self.notify.ready(f"{self.state}; {self.build.name} at {self.build.rate_hz:g} Hz")
        self._wd_next = 0.0
        try:
            reason = self.loop.run(max_ticks=max_ticks, until=until, should_stop=self._shutdown.is_set)
        finally:
            self._run_thread = None
        return reason

    def close(self) -> None:
        """Stop command to the nodes (disabled, zero rates, grounded), telemetry flushed, links closed."""
        if self._closed:
            return
        self._closed = True
        self.notify.stopping("shutting down")
        if self._opened:
            now = self.clock.now()
            safe = self._safe_cmd(enable=False)
            for _ in range(2):
                try:
                    self.bus.write(safe, self.ticks, now)
                    self.ticks += 1
                except Exception:
                    pass
            self._event("state", f"daemon closed from {self.state}", {"state": self.state})
            self._publish_telemetry(now, force=True)
        # commands still queued get an answer
        while self._cmdq:
            _, _, fut = self._cmdq.popleft()
            if fut is not None and not fut.done():
                fut.set_result(pl.reply_err("daemon shutting down"))
        try:
            self.selector.close()
        finally:
            try:
                self.net.close()
            finally:
                self.bus.close()

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    # ================================================================ stats
    @property
    def stats(self) -> dict:
        ls = self.loop.stats()
        return {
            "ticks": self.ticks,
            "overruns": ls["overruns"],
            "skipped": ls["skipped"],
            "lateness_us": ls["lateness_us"],
            "tick_us": self.tick_ring.stats(1e6),
            "pose_to_can_us": self.pose_to_can.stats(1e6),
            "selection": {"count": self.sel_count, "late": self.sel_late, "last_ms": self.sel_last_ms,
                          "worker": self.selector.worker},
            "counters": dict(self.counters),
        }

    # ================================================================ events
    def _event(self, kind: str, msg: str, detail: dict | None = None) -> None:
        now = self.clock.now()
        doc = {"v": pl.PAYLOAD_VERSION, "t": _f(now - (self.t_open if self.t_open is not None else now)), "kind": kind, "msg": msg,
               "state": self.state, "detail": detail or {}}
        self.events.append(doc)
        journal.log_event(kind, msg, self.state, detail)
        try:
            self.net.publish_event(doc)
        except Exception:
            self.counters["event_publish_errors"] += 1

    def _set_state(self, new: str, why: str) -> None:
        if new != self.state:
            old = self.state
            self.state = new
            self._event("state", f"{old} -> {new}: {why}", {"from": old, "to": new, "reason": why})
            self.notify.status(f"{new}: {why}")

    def _controlled_stop(self, reason: str, guard: str) -> None:
        self.counters[f"guard_{guard}"] += 1
        self.stop_reason = reason
        self._ground_all()
        self._event("guard", f"{guard}: {reason}", {"guard": guard})
        self._set_state(STOPPED, reason)

    def _fault(self, reason: str) -> None:
        self.fault_reason = reason
        self._ground_all()
        self._set_state(FAULT, reason)

    def _ground_all(self) -> None:
        self.sup = sv.grounded(self.sup_ctx, self.sup)

    # ================================================================ commands
    def _command_entry(self, verb: str, payload: bytes):
        """Validate; answer at once (bytes) or enqueue and return (future, accepted reply)."""
        try:
            args = pl.parse_command(verb, payload, self.cmd_limits)
        except pl.PayloadError as e:
            self.counters["commands_rejected"] += 1
            return pl.reply_err(str(e))
        except Exception as e:  # never escape
            self.counters["commands_rejected"] += 1
            return pl.reply_err(f"invalid request: {type(e).__name__}: {e}")
        if verb == "status":
            return pl.reply_ok(self.status())
        if verb == "config":
            return pl.reply_ok(self._config_doc()["build"])
        fut: Future = Future()
        item = (verb, args, fut)
        if verb == "estop":
            self._cmdq.appendleft(item)  # jumps the queue
        else:
            self._cmdq.append(item)
        self.counters["commands_queued"] += 1
        return fut, pl.reply_ok({"accepted": True, "verb": verb, "applied": "at the next tick"})

    def handle_command(self, verb: str, payload: bytes | str | None = b"", timeout: float | None = None) -> bytes:
        """What the queryable calls; usable directly. When the loop runs in another thread, waits up to
        `timeout` (default 1 s) for the outcome; otherwise (lock-step, same thread) replies 'accepted'
        and the command is applied by the next tick()."""
        if isinstance(payload, str):
            payload = payload.encode()
        res = self._command_entry(verb, payload if payload is not None else b"")
        if isinstance(res, bytes):
            return res
        fut, accepted = res
        if self._run_thread is not None and self._run_thread != threading.get_ident():
            try:
                return fut.result(timeout=1.0 if timeout is None else timeout)
            except Exception:
                return accepted
        return accepted

    def _apply_commands(self) -> None:
        while self._cmdq:
            verb, args, fut = self._cmdq.popleft()
            try:
                ok, out = self._apply(verb, args)
            except Exception as e:
                ok, out = False, f"internal error: {type(e).__name__}: {e}"
            reply = pl.reply_ok(out) if ok else pl.reply_err(out)
            self.counters["commands_applied" if ok else "commands_refused"] += 1
            self._event("command", f"{verb}: {'ok' if ok else out}", {"verb": verb, "ok": ok, **args})
            if fut is not None and not fut.done():
                fut.set_result(reply)

    def _apply(self, verb: str, args: dict):
        now = self.clock.now()
        st = self.state
        if verb == "estop":
            self.bus.estop(now)
            self._ground_all()
            self._set_state(ESTOP, "e-stop command")
            return True, {"state": self.state}
        if verb == "reset":
            if st == RUNNING:
                return False, "reset refused while RUNNING: stop first"
            self.bus.reset(now)
            self.pose_guard.rebase()
            self.stop_reason = self.fault_reason = ""
            self._ground_all()
            self._set_state(IDLE, "reset")
            return True, {"state": self.state}
        if verb == "stop":
            if st == RUNNING:
                self.stop_reason = "stop command"
                self._ground_all()
                self._set_state(STOPPED, "stop command")
            return True, {"state": self.state}
        if verb == "start":
            if st in (ESTOP, FAULT):
                return False, f"start refused in {st}: reset first ({self.fault_reason or 'e-stop'})"
            if st == RUNNING:
                return True, {"state": st, "note": "already running"}
            why = self._start_blockers(now)
            if why:
                return False, "start refused: " + why
            self._start(now)
            return True, {"state": self.state, "trajectory": self.trajectory.describe()}
        if verb == "trajectory":
            if self.w is None:
                return False, "no pose received yet: the trajectory starts from the current pose"
            self.traj_spec = dict(args)
            if st == RUNNING:
                self.trajectory = self._make_trajectory(now - self.t_start)
                return True, {"state": st, "trajectory": self.trajectory.describe()}
            return True, {"state": st, "trajectory": dict(args), "note": "used at the next start"}
        return False, f"unknown verb {verb!r}"

    def _start_blockers(self, now) -> str:
        if self.w is None:
            return "no pose received"
        if self.pose_guard.stale(now):
            return f"pose stale ({self.pose_guard.age(now):.3f} s old)"
        r = self.reading
        if r is None or not np.isfinite(r.phi).all():
            return "no CAN feedback from every node"
        if self.faults:
            return "faults: " + ", ".join(self.faults)
        return ""

    def _start(self, now) -> None:
        self.t_start = now
        self.sup = sv.initial_state(self.sup_ctx)  # k = 0: the first interval [t_0, t_1) runs all grounded
        self.pose_guard.anchor(self.w)  # jump reference; freshness stays that of the last capture
        self.stop_reason = ""
        self.trajectory = self._make_trajectory(0.0)
        self._set_state(RUNNING, "start command")

    def _make_trajectory(self, t: float):
        return from_spec(self.traj_spec, self.w, t)

    # ================================================================ status / telemetry
    def status(self) -> dict:
        now = self.clock.now()
        st = self.stats
        return {
            "state": self.state, "faults": list(self.faults), "stop_reason": self.stop_reason,
            "fault_reason": self.fault_reason, "mode": int(self.mode), "mode_label": self.table.label(self.mode),
            "lifted": [bool(x) for x in self.lifted], "pose_age_s": _f(self.pose_guard.age(now)),
            "pose_seq": self.pose_seq, "trajectory": self.trajectory.describe() if self.trajectory else self.traj_spec,
            "counters": {**dict(self.counters), **{f"can_{k}": v for k, v in (self.reading.counters if self.reading else {}).items()},
                         **{f"net_{k}": v for k, v in self.net.counters().items() if k != "last_error"}},
            "timing": {"ticks": st["ticks"], "overruns": st["overruns"], "skipped": st["skipped"],
                       "lateness_us": st["lateness_us"], "tick_us": st["tick_us"], "pose_to_can_us": st["pose_to_can_us"]},
            "selection": st["selection"], "realtime": self.realtime_report, "build": self.build.name,
            "rate_hz": self.build.rate_hz,
        }

    def _config_doc(self) -> dict:
        return {"v": pl.PAYLOAD_VERSION, "build": self.build.raw}

    def _telemetry(self, now) -> dict:
        r = self.reading
        nan_n, nan_w = np.full(self.n, np.nan), np.full(self.n_w, np.nan)
        ls = self.loop.stats()
        t = now - self.t_open
        self._telemetry_seq += 1
        return {
            "v": pl.PAYLOAD_VERSION, "seq": self._telemetry_seq, "t": _f(t),
            "t_ctrl": _f(now - self.t_start) if self.t_start is not None and self.state == RUNNING else None,
            "state": self.state,
            "w": _fl(self.w) if self.w is not None else None, "w_d": _fl(self.w_d),
            "phi": _fl(r.phi if r else nan_n), "phi_dot": _fl(r.phi_dot if r else nan_n),
            "rho_dot": _fl(r.rho_dot if r else nan_w),
            "u": _fl(self.u), "u_scale": _f(self.u_scale),
            "mode": int(self.mode), "mode_label": self.table.label(self.mode),
            "lifted": [bool(x) for x in self.lifted], "pitch": list(r.pitch) if r else ["unknown"] * self.n,
            "s": _f(self.s), "V": _f(self.V), "d_min": _f(self.d_min), "kappa": _f(self.kappa),
            "margin": _f(self.margin),
            "obstacles": [[_f(x), _f(y)] for x, y in self.obstacles],
            "obstacle_vel": [[_f(x), _f(y)] for x, y in self.obstacle_vel],
            "faults": list(self.faults), "stop_reason": self.stop_reason,
            "pose_age_s": _f(self.pose_guard.age(now)), "pose_seq": self.pose_seq,
            "timing": {"ticks": self.ticks, "overruns": ls["overruns"], "skipped": ls["skipped"],
                       "lateness_us": {k: ls["lateness_us"][k] for k in ("p50", "p99", "max")},
                       "tick_us": {k: v for k, v in self.tick_ring.stats(1e6).items() if k in ("p50", "p99", "max")}},
            "selection": {"last_ms": _f(self.sel_last_ms), "fallback": bool(self.sel_fallback), "late": self.sel_late,
                          "worker": self.selector.worker},
        }

    def _publish_telemetry(self, now, force=False) -> None:
        if force or self.ticks % self.telemetry_every == 0:
            doc = self._telemetry(now)
            self.last_telemetry = doc
            try:
                self.net.publish_state(doc)
            except Exception:
                self.counters["telemetry_errors"] += 1

    # ================================================================ the tick
    def tick(self) -> None:
        """Exactly one read -> update -> write at clock.now(). Never raises on bad input."""
        if not self._opened:
            self.open()
        t_wall0 = time.perf_counter()
        now = self.clock.now()
        cmd = None
        try:
            self._read(now)
            self._apply_commands()
            cmd = self._update(now)
            self._healthy = True
        except Exception as e:  # a bug must not leave the motors running
            self.counters["internal_errors"] += 1
            self._healthy = False
            self._event("internal_error", f"{type(e).__name__}: {e}")
            if self.state in (RUNNING, STOPPED, IDLE):
                self._fault(f"internal error: {type(e).__name__}: {e}")
            cmd = None
        if cmd is None:
            cmd = self._safe_cmd(enable=False)
        self._write(cmd, now)
        self.ticks += 1
        self._publish_telemetry(now)
        self.tick_ring.add(time.perf_counter() - t_wall0)
        self._watchdog()

    def _watchdog(self) -> None:
        iv = self.notify.watchdog_interval
        if not iv or not self._healthy:
            return
        t = time.monotonic()  # wall time: the watchdog is the OS's, whatever the daemon's clock
        if t >= self._wd_next:
            self._wd_next = t + iv / 2.0
            self.notify.watchdog()

    def _read(self, now) -> None:
        r = self.bus.read(now)
        self.reading = r
        for kind, msg, detail in r.events:
            self._event(kind, msg, detail)
        # pose
        s = self.net.latest_pose()
        if s is not None and s.arrival != self._pose_arrival:
            self._pose_arrival = s.arrival
            w = s.doc["w"]
            seq, stamp = s.doc.get("seq", 0), s.doc.get("stamp", 0.0)
            running = self.state == RUNNING
            if not running:
                self.pose_guard.rebase()  # jumps matter only while moving: a carried robot may restart
            f = self.pose_guard.check_fresh(seq, stamp, self.wall.now(), now, running)
            v = self.pose_guard.check(w) if f.ok else f
            if not f.ok:
                self._pose_not_fresh(f, now)
            elif v.ok:
                if f.seq_reset:
                    self.counters["pose_seq_reset"] += 1
                    self._event("pose_seq_reset", f"pose seq restarted at {seq} (was {self.pose_guard.last_seq}): "
                                                  f"accepted as a mocap restart", {"seq": seq, "last": self.pose_guard.last_seq})
                self.pose_guard.accept(w, now, seq, f.age_s)
                self.w = np.asarray(w, dtype=float)
                self.pose_seq = seq
                self._pose_fresh_stamp = stamp
            else:
                self.counters["pose_rejected"] += 1
                if self.state == RUNNING:
                    self._controlled_stop(v.reason, "pose")
                else:
                    self._event("pose_rejected", v.reason)
        # obstacles
        o = self.net.latest_obstacles()
        if o is not None and o.arrival != self._obs_arrival:
            self._obs_arrival = o.arrival
            pos = np.array([ob["p"] for ob in o.doc["obstacles"]], dtype=float).reshape(-1, 2)
            self.obstacle_vel = self.vel_est.update(now, pos)
            self.obstacles = pos
            self._obs_seen = now
        # malformed input counters from the network side become events
        c = self.net.counters()
        bad = (c.get("pose_bad", 0), c.get("obstacles_bad", 0))
        if bad != self._last_net_bad:
            self._event("bad_input", f"malformed pose/obstacle samples: pose {bad[0]}, obstacles {bad[1]}",
                        {"pose_bad": bad[0], "obstacles_bad": bad[1], "last_error": c.get("last_error", "")})
            self._last_net_bad = bad

    def _pose_not_fresh(self, f, now) -> None:
        """A pose that is not new or not recent: ignored (the last accepted capture keeps ageing),
        counted per kind, reported as a `pose_not_fresh` event at most once per second per kind."""
        self.counters[f"pose_{f.kind}"] += 1
        due, held = self._input_reports.due(f.kind, now)
        if due:
            self._event("pose_not_fresh", f.reason + (f" ({held} more since the last report)" if held else ""),
                        {"kind": f.kind, "count": self.counters[f"pose_{f.kind}"], "age_s": _f(f.age_s)})

    def _safe_cmd(self, enable: bool) -> ActuatorCommand:
        return ActuatorCommand(np.zeros(self.n), np.zeros(self.n_w), np.zeros(self.n, dtype=bool), enable)

    def _update(self, now) -> ActuatorCommand:
        r = self.reading
        self.faults = list(r.faults)
        if self.selector.degraded_reason and not self.counters["selector_degraded_reported"]:
            self.counters["selector_degraded_reported"] = 1
            self._event("selection_worker", f"selection worker degraded to inline: {self.selector.degraded_reason}")
        if self.faults and self.state in (RUNNING, STOPPED):
            self._fault("CAN fault: " + ", ".join(self.faults))
        if self.state == ESTOP:
            self.bus.estop(now)  # keep asserting the e-stop on the bus
        if self.state != RUNNING:
            self.sup = sv.at_rest(self.sup_ctx, self.sup)
            return self._safe_cmd(enable=self.state == STOPPED)
        # ---- RUNNING: the pose guard (input checking), then the supervisor
        if self.pose_guard.stale(now):
            self._controlled_stop(f"pose stale: no new pose for {self.pose_guard.age(now):.3f} s "
                                  f"(> {self.pose_guard.timeout_s} s)", "pose_stale")
            return self._safe_cmd(enable=True)
        tc = now - self.t_start
        k = sv.switch_due(self.sup_ctx, self.sup, tc)
        sel = self._switch(k) if k is not None else None
        age = now - self._obs_seen if len(self.obstacles) else 0.0
        inputs = sv.TickInputs(t=tc, w=self.w, phi=r.phi, obstacles=self.obstacles, obstacle_vel=self.obstacle_vel,
                               trajectory=self.trajectory, obstacle_age=age, selection=sel)
        cmd, self.sup, events = sv.supervise(self.sup_ctx, self.sup, inputs)
        if cmd.switched and sel is not None:
            self.sel_count += 1
            self.sel_last_ms = sel.elapsed_ms
            self.sel_fallback = sel.fallback
        for ev in events:
            self._supervisor_event(ev)
        if cmd.stopped:
            return self._safe_cmd(enable=True)
        if cmd.u_scale < 1.0:
            self.counters["rate_limited_ticks"] += 1
        self.w_d = cmd.w_d
        self.s, self.V, self.d_min, self.kappa, self.margin = cmd.s, cmd.V, cmd.d_min, cmd.kappa, cmd.margin
        if cmd.request is not None:
            self._submit(cmd.request)
        return ActuatorCommand(cmd.u[: self.n].copy(), cmd.u[self.n:].copy(), cmd.lifted.copy(), True)

    def _supervisor_event(self, ev: sv.Event) -> None:
        """A supervisor event -> counters, the event stream, and (a stop request) the controlled stop."""
        d = dict(ev.detail)
        if ev.kind == "stop":
            self._controlled_stop(d["reason"], d["guard"])
            return
        if ev.kind == "guard":
            self.counters[f"guard_{d['guard']}"] += 1
        elif ev.kind == "mode_switch":
            self.counters["mode_switches"] += 1
        elif ev.kind == "selection_late":
            self.sel_late += 1
            self.sel_fallback = True
            d["worker"] = self.selector.worker
        self._event(ev.kind, ev.msg, d)

    def _submit(self, req: sv.SelectionRequest) -> None:
        try:
            self.selector.submit(req.k, req.prediction, req.current.copy())
        except Exception as e:
            self.counters["selection_errors"] += 1
            self._event("selection_error", f"submit: {type(e).__name__}: {e}")

    def _switch(self, k: int):
        """The selection result for t_k (None if it is not there in time or the selector failed)."""
        try:
            return self.selector.take(k, wait=self.sel_wait_timeout if self.sel_wait else 0.0)
        except Exception as e:  # the selector must never take the loop down
            self.counters["selection_errors"] += 1
            self._event("selection_error", f"{type(e).__name__}: {e}")
            return None

    def _write(self, cmd: ActuatorCommand, now) -> None:
        try:
            self.bus.write(cmd, self.ticks, now)
        except Exception as e:
            self.counters["write_errors"] += 1
            self._event("can_tx_error", f"bus write failed: {type(e).__name__}: {e}")
        if self._pose_fresh_stamp is not None:
            self.pose_to_can.add(max(0.0, self.wall.now() - self._pose_fresh_stamp))
            self._pose_fresh_stamp = None
