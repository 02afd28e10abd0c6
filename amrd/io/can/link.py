"""CAN link: python-can bus + firmware_protocol codec, implementing the runtime's `BusPort`.

The bus is chosen only by configuration (build section `can`: `interface`, `channel`; e.g.
socketcan/can0 on the robot, virtual/<any> in tests) or passed in already open.

Per tick `write()` sends one Command per node (axis order), then one Sync; with `can.fd` (protocol 2,
CAN FD with bit-rate switching) it sends CommandHigh (only when a node id is above 8), then one
SyncCommand carrying the Sync and every node's set-points, and the nodes answer with one Feedback frame
each (joint and wheels). `read()` drains the
receive queue without blocking, bounded by wall time (`can.rx_budget` x the control period), and
decodes Feedback / WheelFeedback / Heartbeat. Nothing here raises into the loop: error frames,
bus-off, failed sends (any exception from the bus), unknown or short frames, node faults and
missing heartbeats/feedback become counters, events and fault names (`BusReading.faults`):

  can_closed          no bus
  can_bus_off         the controller reported bus-off (until reset())
  can_tx              >= safety.can_tx_error_limit consecutive sends failed
  can_tx_rate         > safety.can_tx_failure_rate of the sends of the last can_tx_failure_window_s failed
  can_rx_overload     can.rx_overload_ticks consecutive ticks whose drain ended with the budget spent
                      or read a frame older than safety.feedback_timeout_s (the link cannot keep up)
  can_foreign_master  a Sync / Command / Reset / EStop release this link did not send, in the last
                      can.foreign_master_hold_s: another master on the bus
  can_foreign_estop   an EStop assertion this link did not send (an e-stop button or another master)
  can_bus_silent      every node of a bus left the last k Syncs unanswered at once (one cause: the bus, its
                      cable, its power or the host; or, their Feedback still arriving with old counters, what
                      runs the nodes), instead of their nodeK_feedback / nodeK_heartbeat
  can_bus_passive     the controller is error-passive (error frame CAN_ERR_CRTL_*_PASSIVE, or bus.state: polled
                      every STATE_POLL_S, 50 ms)
                      (on several buses both name the channel: can_bus_silent:can1; amrd.io.can.guard.BusWatch)
  nodeK_feedback      node K has not answered the last k Syncs this link sent (k =
                      safety.feedback_missed_syncs, default feedback_timeout_s x rate_hz): no Feedback, or
                      Feedback whose Counter names a Sync more than k old
  nodeK_heartbeat     no Heartbeat from node K for safety.heartbeat_timeout_s
  nodeK_fault / _estop / _protocol_version / _faults:...   what node K reports

Time of a received frame: its own timestamp (`msg.timestamp`; python-can's virtual and socketcan
buses stamp frames on the host's wall clock, time.time()). A backend whose stamps are on another
clock is mapped through the smallest offset seen; a frame without a stamp counts at its read
time. Feedback freshness is counted in Syncs, not seconds: a Feedback answers the Sync its Counter names
(the Command in effect at the node: protocol 1 the counter of the Commands sent just before that Sync,
protocol 2 the Sync's tick mod 256; the transmit half gives the ledger each Sync's Command number), the
newest such Sync at most 255 before the stamp's Sync (the newest Sync sent, on the same wall clock,
before the frame was stamped: a node answers after the Sync, never before); the stamp's Sync when the
counter cannot be placed (a counter this link never sent; a node reporting FAULT / ESTOP, which holds
its last Command). So a node that answers old Syncs with fresh stamps (a node, or the HIL's nodes'
process, that fell behind) is missing, a Feedback that waited in a flooded queue answers only the Sync
it names (never one after its stamp), and a stalled host that sent no Syncs makes no node missing.
amrd/io/can/shared.py (SyncLedger) has the rule.

Own frames: python-can buses normally do not return a socket's own frames; when a bus may
(`receive_own_messages`, CAN_RAW_RECV_OWN_MSGS, or unknown), the last frames sent are kept and
a received host frame equal to one of them is taken as its echo (each sent frame matches once).

Wheel mapping: wheel k of the build (0-based, on axis j_k) is wheel slot 0 or 1 of the node of
axis j_k, in order of appearance in geometry.active_wheels.

Optional trace: `can.trace` = a file name; python-can's `can.Logger` picks the format from the
suffix (amrd.build.config.TRACE_SUFFIXES: .asc, .blf, .csv, .log = candump, .trc); every sent and
received frame is logged. A trace that cannot be created refuses open() (CanSetupError).

The rooms: amrd/io/can/setup.py (opening the bus, CanSetupError), can_trace.py (the trace writer),
can_tables.py (compiled encoders / decoders; rxcodec.py: the receive path's lean decoders), fastrx.py (how read() takes a frame from a bus: the fast
reader chosen once per bus), can_setpoints.py (the one path of values between the
controller and the nodes: clamp, calibration, node slots out; calibration back), can_rx.py (the drain, frame times, decoding, answered
Syncs), can_tx.py (write(), sends), txframes.py (the tick's frames packed by one function generated from the
DBC), fasttx.py (how a frame goes on a bus: the transmitter chosen once per bus), can_guard.py (foreign master, own echoes, send accounting, fault
names), can_shared.py (the Sync ledger and the event sink both halves use). This module composes them:
CanLink, its lifecycle, the e-stop repeat and the fault list.
"""
from __future__ import annotations

import math

import can
import firmware_protocol as fp

from amrd.build import calibration
from amrd.runtime.ports import BusReading
from amrd.io.can.fastrx import reader
from amrd.io.can.guard import BusWatch, ForeignWatch, TxAccount, fault_names
from amrd.io.can.rx import CanReceiver
from amrd.io.can.setpoints import SetPointPipeline
from amrd.io.can.bus import bus_may_echo
from amrd.io.can.setup import CanSetupError, open_bus
from amrd.io.can.shared import EventSink, SyncLedger
from amrd.io.can.tables import FastTables
from amrd.io.can.trace import CanTrace
from amrd.io.can.tx import CanSender

__all__ = ["CanLink", "CanSetupError", "open_bus"]

#: how often read() asks the backends for their bus state [s, daemon clock]: at most 20 times a second (a few
#: attribute look-ups and a property per bus, ~5 % of a 100 Hz tick if asked every tick); bus-off and
#: error-passive on SocketCAN also arrive as error frames, which the drain acts on at once
STATE_POLL_S = 0.05


class CanLink:
    """BusPort on a python-can bus. `bus`: an open BusABC (not shut down by close()) or None to
    open one from the build's `can` section.

    Composed of: `tx` (CanSender) and `rx` (CanReceiver), which share only what is passed to both:
    `ledger` (SyncLedger: the Syncs sent and the ones each node answered), `sink` (EventSink: counters
    and events), `foreign` (ForeignWatch: own echoes, other masters) and the trace."""

    def __init__(self, build, bus: can.BusABC | None = None, trace: str | None = None,
                 interface: str | None = None, channel: str | None = None):
        sec = build.can
        saf = build.safety
        self.build = build
        self.fd = bool(sec.fd)
        self.proto = fp.protocol(2 if self.fd else 1)
        self.n = n = build.n
        # calibration (amrd.build.calibration): the measured node per segment, raw <-> calibrated in read()/write()
        self.cal = calibration.from_build(build)
        self.node_ids = list(self.cal.node_ids)
        # wheel k -> (axis, slot)
        slots = []
        used = [0] * n
        for j in build.wheel_axis:
            slots.append((int(j), used[j]))
            used[j] += 1
        self.wheel_slots = slots
        self.n_wheels_of = used
        self._own_bus = bus is None
        self._iface, self._chan = interface, channel
        self._trace = CanTrace(trace if trace is not None else sec.trace, sec.channel)
        self.hb_timeout = saf.heartbeat_timeout_s
        self.fb_timeout = saf.feedback_timeout_s
        self.tx_limit = saf.can_tx_error_limit
        self.tx_rate_limit = saf.can_tx_failure_rate
        self.tx_window = saf.can_tx_failure_window_s
        k = saf.feedback_missed_syncs
        self.fb_syncs = int(k) if k is not None else max(1, int(round(self.fb_timeout * build.rate_hz)))
        self.rx_overload_ticks = sec.rx_overload_ticks
        self.foreign_hold = sec.foreign_master_hold_s
        self._estop_sent_t = -math.inf  # daemon clock of the last EStop assertion sent
        # shared by both halves
        self.sink = EventSink()
        self.counters = self.sink.counters
        self.ledger = SyncLedger(n, self.fb_syncs)
        self.foreign = ForeignWatch(self.foreign_hold, n)
        self._txa = TxAccount(self.counters, self.tx_limit, self.tx_rate_limit, self.tx_window)
        # the one path of values between the controller and the nodes (both protocols, both directions)
        self.setpoints = SetPointPipeline.for_protocol(self.proto, self.cal, slots, n)
        tables = FastTables(self.proto, self.fd, self.node_ids, slots, n)
        self.tx = CanSender(self.proto, self.node_ids, tables, self.setpoints, self.ledger, self.sink, self._txa,
                            self.foreign, self._trace)
        self.rx = CanReceiver(self.proto, self.node_ids, slots, tables, self.ledger, self.sink, self.foreign,
                              self._trace, sec.rx_budget / build.rate_hz, self.fb_timeout, self.rx_overload_ticks)
        self.tx.bus = bus
        # the buses as wholes: per channel (None: the one bus) the indices of its nodes
        where = {k: x["channel"] for x in (sec.buses or []) for k in x["nodes"]}
        chans = [x["channel"] for x in sec.buses] if sec.buses else [None]
        self.buses = BusWatch([(c, [i for i, nid in enumerate(self.node_ids) if where.get(nid) == c])
                               for c in chans], channel or sec.channel)
        self._bus_state: dict = {}  # channel -> the backend's last reported can.BusState
        self._state_due = -math.inf  # daemon clock of the next bus-state poll (STATE_POLL_S)
        self._take = self._take_of = None  # how read() takes the next frame (amrd.io.can.fastrx), of which bus
        self.rx.by_channel = self.buses.multi

    # ------------------------------------------------------------ lifecycle
    def open(self, now: float) -> None:
        """Open the bus (unless given) and the trace. Raises CanSetupError (one line naming the
        interface or the file and the fix) when either cannot be used: a trace that was asked for
        and cannot be written refuses the start rather than running without it."""
        self._trace.open()
        if self._bus is None:
            try:
                self._bus = open_bus(self.build.section("can"), self._iface, self._chan)
            except BaseException:
                self._trace.close()
                raise
        self.foreign.echo = bus_may_echo(self._bus)
        self._take_of = None  # the reader is chosen at the first read, with the trace as open() left it
        self._state_due = -math.inf
        self._trace.attach(self._bus, self._chan or self.build.can.channel)
        self._txa.opened(now)
        self.rx.started(now)

    def close(self) -> None:
        self._trace.close()
        if self._own_bus and self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception:
                pass
        self._bus = None

    @property
    def _bus(self):
        """The open bus (None: closed); the transmit half sends on it, read() drains it."""
        return self.tx.bus

    @_bus.setter
    def _bus(self, bus) -> None:
        self.tx.bus = bus

    @property
    def _echo(self) -> bool:
        """Whether the bus may return this socket's own frames (set at open(); tests set it)."""
        return self.foreign.echo

    @_echo.setter
    def _echo(self, v: bool) -> None:
        self.foreign.echo = bool(v)

    # ------------------------------------------------------------ BusPort
    def write(self, cmd, tick: int, now: float) -> None:
        self.tx.write(cmd, tick, now)

    def estop(self, now: float = 0.0) -> None:
        """Assert the e-stop: at once, then repeated every fp.ESTOP_REPEAT_S (the DBC's cycle time, 100 ms)
        however often it is called (the daemon calls it every tick in ESTOP). Half a period of tolerance so
        that a 100 Hz loop repeats every 10th tick, not every 11th."""
        if self._bus is not None and now - self._estop_sent_t >= fp.ESTOP_REPEAT_S - 0.5 / self.build.rate_hz:
            if self.tx.send_msg(fp.EStop(True), now):
                self._estop_sent_t = now

    def release_estop(self, now: float = 0.0) -> None:
        self._estop_sent_t = -math.inf  # the next assertion goes out at once
        if self._bus is not None:
            self.tx.send_msg(fp.EStop(False), now)

    def reset(self, now: float = 0.0) -> None:
        self._estop_sent_t = -math.inf
        if self._bus is not None:
            self.tx.send_msg(fp.EStop(False), now)
            self.tx.send_msg(fp.Reset(0, fp.ResetAction.CLEAR_FAULTS), now)
        self.rx.bus_off = False
        self.rx.off.clear()
        self.rx.passive.clear()
        self._bus_state.clear()
        self._state_due = -math.inf  # what the backends say now, at the next read

    def read(self, now: float) -> BusReading:
        bus = self._bus
        rx = self.rx
        if bus is not None:
            if self._take_of is not bus:  # chosen once per bus (a trace logs python-can's Messages: its recv)
                self._take, self._take_of = reader(bus, self._trace.logger is not None), bus
            rx.drain(bus, now, self._take)
            if now >= self._state_due:
                self._state_due = now + STATE_POLL_S
                self._poll_state(bus, now)
        faults = self._faults(now)
        events = self.sink.take()
        phi, phi_dot, rho, rho_dot = self.setpoints.reading(rx.phi, rx.phi_dot, rx.rho, rx.rho_dot)
        return BusReading(
            phi=phi, phi_dot=phi_dot, rho=rho, rho_dot=rho_dot,
            pitch=list(rx.pitch), feedback_age=now - rx.last_fb, node_state=list(rx.node_state),
            faults=faults, events=events, counters=dict(self.counters),
        )

    @property
    def feedback_age(self):
        """Per read that took a frame, the age of the newest frame when the read began [s] (an
        amrd.runtime.loop.Ring; amrd.io.can.rx): the daemon's timing `feedback_age_us`."""
        return self.rx.feedback_age

    def node_table(self, now: float) -> list[dict]:
        """What the link knows of each segment's node (read-only; the status document's `nodes`, amrctl nodes):
        id, segment (1-based), bus channel, state, protocol version and heartbeat age (None before the first
        heartbeat), feedback age (None before the first Feedback), error code and latched fault names, then the
        node's counters since the daemon started (amrd.io.can.shared.NODE_COUNTER_NAMES)."""
        sec = self.build.can
        where = {k: b["channel"] for b in (sec.buses or []) for k in b["nodes"]}
        rx = self.rx
        rows = []
        for i, nid in enumerate(self.node_ids):
            heard = rx.node_version[i] is not None
            # NaN: never a Feedback. An age is never negative: a status query that took its `now` before the
            # tick that read the frame (the loop thread ran in between) would say -50 ms
            fb = max(0.0, float(now - rx.last_fb[i])) if math.isfinite(rx.phi[i]) else math.inf
            rows.append({"node": int(nid), "segment": i + 1, "bus": where.get(nid, self._chan or sec.channel),
                         "state": rx.node_state[i], "protocol_version": rx.node_version[i],
                         "heartbeat_age_s": round(max(0.0, float(now - rx.last_hb[i])), 4) if heard else None,
                         "feedback_age_s": round(fb, 4) if math.isfinite(fb) else None,
                         "error_code": int(rx.node_error[i]),
                         "faults": fault_names(rx.node_faults[i]) if rx.node_faults[i] else "",
                         "feedback_frames": rx.feedback_frames[i], "missed_syncs": self.ledger.missed_syncs[i],
                         "bad_frames": rx.bad_frames[i], "heartbeat_gaps": rx.heartbeat_gaps[i],
                         "fault_reports": rx.fault_reports[i], "error_reports": rx.error_reports[i]})
        return rows

    def _poll_state(self, bus, now: float) -> None:
        """The backends' own bus state (python-can `bus.state`: ACTIVE / PASSIVE / ERROR = bus-off) of every
        bus, acted on when it changes (a backend without one always says ACTIVE)."""
        multi = getattr(bus, "buses", None)
        pairs = zip(bus.names, multi) if multi is not None and hasattr(bus, "names") else ((None, bus),)
        for ch, b in pairs:
            try:
                st = b.state
            except Exception:  # a backend that cannot tell
                continue
            if st == self._bus_state.get(ch, can.BusState.ACTIVE):
                continue
            self._bus_state[ch] = st
            rx = self.rx
            if st == can.BusState.ERROR:
                rx.off.add(ch)
                if not rx.bus_off:
                    on = f" on {ch}" if ch else ""
                    self.sink.event(now, "can_bus_off", f"CAN controller is bus-off{on}", {"channel": ch}, force=True)
                rx.bus_off = True
            else:
                rx.set_passive(ch, st == can.BusState.PASSIVE, now)

    def _faults(self, now) -> list[str]:
        rx, led = self.rx, self.ledger
        txa, foreign = self._txa, self.foreign
        tx_rate_bad = self.counters["tx_errors"] > 0 and txa.rate_bad(now)
        if (self._bus is not None and not rx.bus_off and txa.consecutive < self.tx_limit and not tx_rate_bad
                and rx.rx_behind < self.rx_overload_ticks and not rx.passive and now - foreign.master_t > self.foreign_hold
                and now - foreign.estop_t > self.foreign_hold
                and not any(rx.node_bad) and now - min(rx.last_hb.tolist()) <= self.hb_timeout
                and not led.any_missing()):
            if self.buses.silent:
                self.buses.silent.clear()  # every bus answers again
            return []  # the common case: nothing to name (the loop below would find nothing)
        out = []
        if self._bus is None:
            out.append("can_closed")
        if rx.bus_off:
            out.append("can_bus_off")
        if txa.stuck():
            out.append("can_tx")
        if tx_rate_bad:
            out.append("can_tx_rate")
        if rx.rx_behind >= self.rx_overload_ticks:
            out.append("can_rx_overload")
        if foreign.master_active(now):
            out.append("can_foreign_master")
        if foreign.estop_active(now):
            out.append("can_foreign_estop")
        missing = [led.missing(i) for i in range(self.n)]
        late = [led.count - 1 - led.answered[i] if led.late(i) else None for i in range(self.n)]
        bus_faults, quiet = self.buses.judge(now, missing, rx.last_fb, rx.off, rx.passive, self.sink.event,
                                             late if any(x is not None for x in late) else None)
        out += bus_faults
        for i, nid in enumerate(self.node_ids):
            if i not in quiet and now - rx.last_hb[i] > self.hb_timeout:
                out.append(f"node{nid}_heartbeat")
            if i not in quiet and missing[i]:
                out.append(f"node{nid}_feedback")
            st = rx.node_state[i]
            if st in ("FAULT", "ESTOP"):
                out.append(f"node{nid}_{st.lower()}")
            v = rx.node_version[i]
            if v is not None and v != self.proto.PROTOCOL_VERSION:
                out.append(f"node{nid}_protocol_version")
            lf = rx.node_faults[i] & fp.LATCHED_FAULTS
            if lf:
                out.append(f"node{nid}_faults:{fault_names(lf)}")
        return out
