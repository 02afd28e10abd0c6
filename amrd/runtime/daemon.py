"""The daemon: a fixed-rate read -> update -> write loop with a state machine and safety guards.

    from amrd.io.links import make_daemon
    d = make_daemon(build, clock=None, can_bus=None, zenoh_config=None, notify=None)   # the default links
    d = Daemon(build, clock, notify, bus_port=..., net_port=...)                     # any BusPort / NetPort
    d.open(); d.tick(); d.run(max_ticks=None, until=None); d.request_shutdown(); d.close()
    d.handle_command(verb, payload_bytes) -> reply bytes
    d.state (str), d.stats (dict), d.pose_seq (int | None)

Arguments: `build` a validated Build; `clock` MonotonicClock (default) or SteppedClock; `notify` an
sd_notify-like object (amrd.io.sdnotify.SdNotifier; None = no notifications); `bus_port` / `net_port` the
`amrd.runtime.ports` BusPort / NetPort (the CAN and zenoh links, mocks, or `NullNet` for in-process use
without zenoh); `wall_clock=` the UNIX-time source the pose stamps are judged against (default
`SystemWallClock`; lock-step runs pass `TiedWallClock(clock)`). The composition root
`amrd.io.links.make_daemon` builds the default links from the build file (an open python-can bus
`can_bus`, a zenoh.Config `zenoh_config`, `can_trace` overriding can.trace): the runtime itself never
imports zenoh, python-can or the io layer.

Also available: `d.events` (the last 500 events as dicts), `d.last_telemetry` (the last telemetry
document built), `d.selector_worker` (the worker actually in use), `d.realtime_report`.

Cycle of one tick at clock time `now` (never blocks on the network or on another thread):
  guard   the loop-stall guard (amrd.runtime.stall): a tick more than safety.loop_stall_s later than one
          period after the previous one while RUNNING -> controlled stop 'loop stalled N ms'
  read    CAN feedback (phi, phi_dot, rho, pitch, node states, faults), latest pose sample (checked
          by the pose guard), latest obstacle sample (velocity by VelocityEstimator), queued commands
  update  state machine, pose guard; while RUNNING the supervisor (amrd.control.supervisor.supervise:
          mode switching at t_k = k dT with the selection submitted at t_k - lead, control law, the
          stability / singularity / joint-limit / non-finite guards, rate limits); its events become
          this daemon's events, counters and state transitions (a stop request -> STOPPED)
  write   one Command per node + Sync; telemetry at zenoh.telemetry_hz; watchdog while healthy

The tick's time is split into read / supervise / write / publish (wall and the loop thread's CPU time,
amrd.runtime.ticksplit: `d.split`, `stats["tick_split_us"]`, telemetry `timing.tick_split`). When `run()`
drives the loop in real time the telemetry document is built off the loop thread from a snapshot the tick
hands over (amrd.runtime.publisher); direct `tick()` calls build it at once.

The rooms: the state machine and what each command does (amrd.runtime.machine, pure), the pose and
obstacle intake (amrd.runtime.intake), the guarded controller (amrd.control.supervisor, pure), the
published documents (amrd.runtime.telemetry, amrd.runtime.publisher); the views of their state and the
documents the daemon answers with (amrd.runtime.daemon_views), the operator's commands and the selector
calls (amrd.runtime.daemon_calls). This class wires them: the tick moves data between them
and the ports and executes their decisions.
"""
from __future__ import annotations

import collections
import math
import threading
import time

import numpy as np

from amrd import payloads as pl  # the versioned wire documents (pure JSON, no I/O)
from amrd.build.config import Build
from amrd.control import manual, supervisor as sv
from amrd.control.trajectory import from_spec
from amrd.model.modes import mode_table
from amrd.runtime import bus_watch, journal, machine as mc, phaselock, realtime, stall, telemetry as tm
from amrd.runtime.clock import MonotonicClock, SystemWallClock
from amrd.runtime.cpu_latency import CpuLatencyRequest
from amrd.runtime.daemon_calls import DaemonCalls
from amrd.runtime.daemon_views import DaemonViews
from amrd.runtime.inbox import CommandInbox
from amrd.runtime.intake import Intake
from amrd.runtime.loop import FixedRateLoop, Ring
from amrd.runtime.ports import ActuatorCommand, NullNotifier
from amrd.runtime.publisher import TelemetryPublisher
from amrd.runtime.selector import Selector
from amrd.runtime.tail import MissTail
from amrd.runtime.ticksplit import TickSplit

IDLE, RUNNING, STOPPED, ESTOP, FAULT = mc.IDLE, mc.RUNNING, mc.STOPPED, mc.ESTOP, mc.FAULT
VERBS = pl.COMMAND_VERBS


class Daemon(DaemonViews, DaemonCalls):
    def __init__(self, build: Build, clock=None, notify=None, *, bus_port, net_port, wall_clock=None):
        self.build = build
        self.clock = clock or MonotonicClock()
        self.wall = wall_clock or SystemWallClock()
        self.notify = notify or NullNotifier()
        self.n, self.n_w, self.m = build.n, build.n_w, build.m
        self.period = 1.0 / build.rate_hz
        rt = build.realtime
        self.sup_ctx = sv.Context.from_build(build, table=mode_table(build))  # the guarded controller's constants
        self.table = self.sup_ctx.table
        self.controller = self.sup_ctx.controller
        self.lead = self.sup_ctx.lead
        self.manual_ctx = manual.ManualContext.from_build(build)  # home / jog (MANUAL)
        self.t_manual = None  # clock time the home / jog began
        self.cmd_limits = pl.CommandLimits(speed_max=build.wheel_rate_max * build.r_w, radius_min=2.0 * build.l,
                                           n_joints=build.n, manual_rate_max=self.manual_ctx.rate_max)
        self.sel_wait = bool(rt.selection_wait)
        self.sel_wait_timeout = float(rt.selection_wait_timeout_s)
        self.selector = Selector(build, self.table, self.controller, rt.selection_worker)
        self.bus = bus_port
        self.net = net_port
        self.counters = collections.Counter()
        self.intake = Intake(build, self.wall, self.counters)
        self.loop_stall_limit = build.safety.loop_stall_s
        self._prev_tick_now = None  # clock time of the previous tick (the loop-stall guard's reference)
        self.loop_stall_max = 0.0  # the longest stall seen [s], any state
        self._last_tick_s = 0.0  # how long the previous tick took (wall) [s]: part of a stall or not
        self.loop = FixedRateLoop(self.clock, self.period, self.tick)
        phaselock.attach(self, build)  # realtime.phase_lock: the tick follows the pose stream (off by default)
        tz = build.zenoh.telemetry_hz
        self.telemetry_every = max(1, int(round(build.rate_hz / tz)))
        # state
        self.ms = mc.MachineState()  # state, stop/fault reasons, the trajectory spec
        self.sup = sv.initial_state(self.sup_ctx)  # mode, lifted, k, u, u_scale, w_dot: see the properties
        self.faults: list[str] = []
        self.bus_watch = bus_watch.BusWatch()  # the IDLE warning about silent or faulted nodes
        self.trajectory = None
        self.t_start = None
        self.t_open = None
        self.reading = None
        self.w_d = np.zeros(3)
        self.s = self.V = self.kappa = 0.0
        self.d_min = math.inf
        self.margin = math.inf
        self.inbox = CommandInbox(self.cmd_limits, self.counters, self._answer_now)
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
        self.events: collections.deque = collections.deque(maxlen=500)
        self.split = TickSplit()  # read / supervise / write / publish, wall and cpu
        self.tick_tags: list[str] = []  # what this tick did (the missed periods' record reads it)
        self.tail = MissTail(self.period, self.split, self.tick_tags, virtual=getattr(self.clock, "virtual", False),
                             state=lambda: self.ms.state)
        self.loop.tail = self.tail  # every missed period with its wake-up, split, tags, the threads' CPU
        self.publisher = TelemetryPublisher(self.net, self.counters, self.split)
        self._wd_next = 0.0
        self._plan_next = math.inf  # clock time the path ahead is published next (event 'plan', while RUNNING)
        self.realtime_report: list = []
        self.cpu_latency = CpuLatencyRequest(rt.cpu_dma_latency_us)  # realtime.cpu_dma_latency_us, during run()
        if hasattr(self.clock, "early_s"):  # realtime.wake_early_s: the real-time clock's yielding wait
            self.clock.early_s = float(rt.wake_early_s)
        self._healthy = True

    # ================================================================ lifecycle
    def open(self) -> None:
        if self._opened:
            return
        now = self.clock.now()
        self.t_open = now
        self.selector.start()
        if self.selector.degraded_reason:
            self._event("selection_worker", f"selection worker degraded to inline: {self.selector.degraded_reason}")
        self.bus.open(now)
        self.net.open(self.inbox.submit)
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
        if not getattr(self.clock, "virtual", False):
            # the telemetry document off the loop thread (amrd.runtime.publisher), started BEFORE the loop's
            # real-time knobs: a thread inherits its starter's SCHED_FIFO priority and CPU affinity, and a
            # publisher at the loop's priority on the loop's core would hold that core (and the interpreter
            # lock) while the loop's next period is due
            self.publisher.start()
        try:
            self.realtime_report = (realtime.apply(self.build.section("realtime")) + list(self.selector.worker_report)
                                    + list(getattr(self.net, "realtime_report", []))  # zenoh_fifo_priority
                                    + [self.cpu_latency.acquire()])  # held while the loop runs
            # the daemon's helper threads that take the interpreter lock (the telemetry publisher, the journal's
            # line writer, the selection worker's reaper, the network link's own): SCHED_FIFO below the loop, so
            # ordinary load never preempts one holding the lock
            helpers = ([("amrd-telemetry", self.publisher.native_id)] + journal.helper_threads()
                       + self.selector.helper_threads() + list(getattr(self.net, "helper_threads", list)()))
            self.realtime_report += realtime.helpers(self.build.section("realtime"), helpers,
                                                     getattr(self.net, "callback_threads", list)())
            for r in self.realtime_report:
                if r["requested"] and not r["applied"]:
                    self._event("realtime", f"{r['knob']} not applied: {r['detail']}", r)
            self.notify.ready(f"{self.state}; {self.build.name} at {self.build.rate_hz:g} Hz")
            self._wd_next = 0.0
            self.tail.start()  # on this (the loop's) thread, after its real-time knobs
            reason = self.loop.run(max_ticks=max_ticks, until=until, should_stop=self._shutdown.is_set)
        finally:
            self._run_thread = None
            self.tail.stop()
            self.cpu_latency.release()
            self.publisher.stop()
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
        for _, _, fut in self.inbox.drain():  # commands still queued get an answer
            if not fut.done():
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

    # ================================================================ documents
    def _publish_telemetry(self, now, force=False) -> None:
        if force or self.ticks % self.telemetry_every == 0:
            self.tick_tags.append("telemetry")
            self.publisher.hand(tm.snapshot(self, now), now)

    @property
    def last_telemetry(self) -> dict | None:
        return self.publisher.last

    def _publish_plan(self, now) -> None:
        """While RUNNING, the desired head path ahead (event 'plan') at start, at a new trajectory and every
        telemetry.PLAN_EVERY_S; sampled by the publisher's thread when it runs (amrd.runtime.publisher)."""
        if self.state != RUNNING or now < self._plan_next or self.trajectory is None:
            return
        self._plan_next = now + tm.PLAN_EVERY_S
        self.tick_tags.append("plan")
        self.publisher.hand_plan(self.trajectory, now - self.t_start, self._plan_event)  # sampled off the loop

    def _plan_event(self, detail: dict | None, error: str | None) -> None:
        if error is None:
            self._event("plan", "desired head path ahead", detail)
        else:
            self._event("internal_error", error)

    # ================================================================ events and the machine's decisions
    def _event(self, kind: str, msg: str, detail: dict | None = None) -> None:
        now = self.clock.now()
        doc = {"v": pl.PAYLOAD_VERSION, "t": tm.f(now - (self.t_open if self.t_open is not None else now)),
               "t_wall": tm.f(self.wall.now()), "kind": kind, "msg": msg, "state": self.state, "detail": detail or {}}
        self.events.append(doc)
        self.tick_tags.append(kind)
        journal.log_event(kind, msg, self.state, detail)
        try:
            self.net.publish_event(doc)
        except Exception:
            self.counters["event_publish_errors"] += 1

    def _execute(self, dec: mc.Decision, now: float) -> None:
        """Carry out a machine decision: its actions in order, then its transitions as events."""
        self.ms = dec.state
        for a in dec.actions:
            if a == "bus_estop":
                self.bus.estop(now)
            elif a == "bus_reset":
                self.bus.reset(now)
            elif a == "pose_rebase":
                self.pose_guard.rebase()
            elif a == "ground":
                self.sup = sv.grounded(self.sup_ctx, self.sup)
            elif a == "start":
                self.t_start = now
                self.sup = sv.initial_state(self.sup_ctx)  # k = 0: the first interval [t_0, t_1) runs all grounded
                self.pose_guard.anchor(self.w)  # jump reference; freshness stays that of the last capture
                self.trajectory = from_spec(self.traj_spec, self.w, 0.0)
                self._plan_next = now
            elif a == "manual":
                self.t_manual = now
            elif a == "retrajectory":
                self.trajectory = from_spec(self.traj_spec, self.w, now - self.t_start)
                self._plan_next = now
        for tr in dec.transitions:
            self._event("state", f"{tr.old} -> {tr.new}: {tr.why}", {"from": tr.old, "to": tr.new, "reason": tr.why})
            self.notify.status(f"{tr.new}: {tr.why}")

    def _controlled_stop(self, reason: str, guard: str, detail: dict | None = None) -> None:
        self.counters[f"guard_{guard}"] += 1
        self._event("guard", f"{guard}: {reason}", {"guard": guard, **(detail or {})})
        self._execute(mc.stop(self.ms, reason), self.clock.now())

    def _fault(self, reason: str) -> None:
        self._execute(mc.fault(self.ms, reason), self.clock.now())

    # ================================================================ the tick
    def tick(self) -> None:
        """Exactly one read -> update -> write at clock.now(). Never raises on bad input."""
        if not self._opened:
            self.open()
        t_wall0 = time.perf_counter()
        sp = self.split
        self.tick_tags.clear()
        sp.begin()
        now = self.clock.now()
        cmd = None
        try:
            self._stall_guard(now)
            self._read(now)
            self._apply_commands(now)
            sp.mark()  # read
            cmd = self._update(now)
            self._healthy = True
        except Exception as e:  # a bug must not leave the motors running
            self.counters["internal_errors"] += 1
            self._healthy = False
            self._event("internal_error", f"{type(e).__name__}: {e}")
            if self.state in (RUNNING, STOPPED, IDLE, mc.MANUAL):
                self._fault(f"internal error: {type(e).__name__}: {e}")
            cmd = None
            sp.abandon()  # a tick that raised is not in the split
        sp.mark()  # supervise
        if cmd is None:
            cmd = self._safe_cmd(enable=False)
        self._write(cmd, now)
        sp.mark()  # write
        self.ticks += 1
        self._publish_plan(now)
        self._publish_telemetry(now)
        self._watchdog()
        sp.mark()  # publish
        self._last_tick_s = time.perf_counter() - t_wall0
        self.tick_ring.add(self._last_tick_s)
        sp.commit(self._last_tick_s, self.tick_tags)

    def _stall_guard(self, now: float) -> None:
        """Before anything is read: the robot ran on the previous command for the whole stall, so the
        stop comes first and whatever the stall made stale afterwards is not taken for the cause."""
        s = stall.stall_s(self._prev_tick_now, now, self.period)
        self._prev_tick_now = now
        if s <= 0.0:
            return
        self.loop_stall_max = max(self.loop_stall_max, s)
        lim = self.loop_stall_limit
        if lim is not None and s > lim:
            self.counters["loop_stalls"] += 1  # in any state: the host's record
        reason = stall.verdict(self.state, s, lim)
        if reason is not None:
            self._controlled_stop(reason, stall.GUARD, {"stall_ms": round(s * 1e3, 1),
                                                        "previous_tick_ms": round(self._last_tick_s * 1e3, 1)})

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
        res = self.intake.read(self.net, now, self.state == RUNNING)
        for kind, msg, detail in res.events:
            self._event(kind, msg, detail)
        if res.stop is not None:
            self._controlled_stop(*res.stop)

    def _safe_cmd(self, enable: bool) -> ActuatorCommand:
        return ActuatorCommand(np.zeros(self.n), np.zeros(self.n_w), np.zeros(self.n, dtype=bool), enable)

    def _update(self, now) -> ActuatorCommand:
        r = self.reading
        self.faults = list(r.faults)
        state = self.ms.state
        if self.faults or self.bus_watch.told:  # bus_watch.idle_warning has nothing to say otherwise
            self.bus_watch, warn = bus_watch.idle_warning(self.bus_watch, state, self.faults, now)
            if warn is not None:
                self._event("can_nodes", *warn)
        sel = self.selector
        if sel.degraded_reason and not self.counters["selector_degraded_reported"]:
            self.counters["selector_degraded_reported"] = 1
            self._event("selection_worker", f"selection worker degraded to inline: {sel.degraded_reason}")
        if sel.has_events():
            for msg, detail in sel.take_events():  # a worker lost mid-run: one journal line each
                self.counters["selection_worker_lost"] = sel.lost
                self._event("selection_worker", msg, detail)
        if self.faults and mc.servos_enabled(self.state):
            self._fault("CAN fault: " + ", ".join(self.faults))
        state = self.ms.state
        if state == ESTOP:
            self.bus.estop(now)  # keep asserting the e-stop (the port repeats it every 100 ms, the contract)
        if state == mc.MANUAL:
            return self._manual(now)
        if state != RUNNING:
            self.sup = sv.at_rest(self.sup_ctx, self.sup)
            return self._safe_cmd(enable=state == STOPPED)
        # ---- RUNNING: the pose guard (input checking), then the supervisor
        intake = self.intake
        guard = intake.guard
        if guard.stale(now):
            self._controlled_stop(f"pose stale: no new pose for {guard.age(now):.3f} s "
                                  f"(> {guard.timeout_s} s)", "pose_stale")
            return self._safe_cmd(enable=True)
        ctx, st = self.sup_ctx, self.sup
        tc = now - self.t_start
        k = sv.switch_due(ctx, st, tc)
        sel = self._switch(k) if k is not None else None
        k_pitch = sv.pitch_window(ctx, st, tc)
        nxt = self._peek(k_pitch) if k_pitch is not None else None
        if k is not None:
            self.tick_tags.append("switch_due" if sel is None else "selection_taken")
        if nxt is not None:
            self.tick_tags.append("selection_peeked")
        inputs = sv.tick_inputs(tc, intake.w, r.phi, intake.obstacles, intake.obstacle_vel, self.trajectory,
                                intake.obstacle_age(now), sel, nxt, intake.obstacle_radius)
        cmd, self.sup, events = sv.supervise(ctx, st, inputs)
        if cmd.switched and sel is not None:
            self.sel_count += 1
            self.sel_last_ms = sel.elapsed_ms
            self.sel_fallback = sel.fallback
        for ev in events:
            self._supervisor_event(ev)
        if cmd.stop:
            return self._safe_cmd(enable=True)
        if cmd.u_scale < 1.0:
            self.counters["rate_limited_ticks"] += 1
        self.w_d = cmd.w_d
        self.s, self.V, self.d_min, self.kappa, self.margin = cmd.s, cmd.V, cmd.d_min, cmd.kappa, cmd.margin
        if cmd.request is not None:
            self.tick_tags.append("selection_submitted")
            self._submit(cmd.request)
        n, u = self.n, cmd.u  # read-only arrays (the supervisor's state): the port gets read-only views
        return ActuatorCommand(u[:n], u[n:], cmd.pitch, True)

    def _manual(self, now) -> ActuatorCommand:
        """MANUAL: one tick of the home / jog (amrd.control.manual), wheels grounded at zero rate."""
        self.sup = sv.at_rest(self.sup_ctx, self.sup)
        st = manual.step(self.manual_ctx, self.ms.manual, self.reading.phi, now - self.t_manual)
        if st.stop:
            self._controlled_stop(st.stop, "manual", {"verb": self.ms.manual["verb"]})
            return self._safe_cmd(enable=True)
        if st.done:
            self._execute(mc.manual_end(self.ms, st.done), now)
            return self._safe_cmd(enable=False)
        return ActuatorCommand(st.u_phi, np.zeros(self.n_w), np.zeros(self.n, dtype=bool), True)

    def _write(self, cmd: ActuatorCommand, now) -> None:
        try:
            self.bus.write(cmd, self.ticks, now)
        except Exception as e:
            self.counters["write_errors"] += 1
            self._event("can_tx_error", f"bus write failed: {type(e).__name__}: {e}")
        lat = self.intake.take_latency()
        if lat is not None:
            self.pose_to_can.add(lat)
