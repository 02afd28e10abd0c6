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
  nodeK_feedback      node K has not answered the last k Syncs this link sent (k =
                      safety.feedback_missed_syncs, default feedback_timeout_s x rate_hz)
  nodeK_heartbeat     no Heartbeat from node K for safety.heartbeat_timeout_s
  nodeK_fault / _estop / _protocol_version / _faults:...   what node K reports

Time of a received frame: its own timestamp (`msg.timestamp`; python-can's virtual and socketcan
buses stamp frames on the host's wall clock, time.time()). A backend whose stamps are on another
clock is mapped through the smallest offset seen; a frame without a stamp counts at its read
time. Feedback freshness is counted in Syncs, not seconds: a Feedback answers every Sync sent
(on the same wall clock) before it was stamped, so a Feedback that waited in a flooded queue
answers only the Syncs before it, and a stalled host that sent no Syncs makes no node missing.

Own frames: python-can buses normally do not return a socket's own frames; when a bus may
(`receive_own_messages`, CAN_RAW_RECV_OWN_MSGS, or unknown), the last frames sent are kept and
a received host frame equal to one of them is taken as its echo (each sent frame matches once).

Wheel mapping: wheel k of the build (0-based, on axis j_k) is wheel slot 0 or 1 of the node of
axis j_k, in order of appearance in geometry.active_wheels.

Optional trace: `can.trace` = a file name; python-can's `can.Logger` picks the format from the
suffix (amrd.config.TRACE_SUFFIXES: .asc, .blf, .csv, .log = candump, .trc); every sent and
received frame is logged. A trace that cannot be created refuses open() (CanSetupError).

The rooms: amrd/io/can_setup.py (opening the bus, CanSetupError), can_trace.py (the trace writer),
can_tables.py (compiled encoders / decoders), can_rx.py (the drain, frame times, decoding, answered
Syncs), can_tx.py (write(), sends), can_guard.py (foreign master, own echoes, send accounting, fault
names). This module composes them: CanLink, its lifecycle, the e-stop repeat and the fault list.
"""
from __future__ import annotations

import math

import numpy as np

import can
import firmware_protocol as fp

from .. import calibration
from ..runtime.ports import BusReading
from .can_guard import ForeignWatch, TxAccount, fault_names
from .can_rx import CanReceiver
from .can_setup import CanSetupError, bus_may_echo, open_bus
from .can_tables import FastTables
from .can_trace import CanTrace
from .can_tx import CanSender

__all__ = ["CanLink", "CanSetupError", "open_bus"]

#: hard bound on the frames of one read (the wall-time budget is the real bound)
_MAX_RX_PER_READ = 100_000


class CanLink(CanReceiver, CanSender):
    """BusPort on a python-can bus. `bus`: an open BusABC (not shut down by close()) or None to
    open one from the build's `can` section."""

    def __init__(self, build, bus: can.BusABC | None = None, trace: str | None = None,
                 interface: str | None = None, channel: str | None = None):
        sec = build.can
        saf = build.safety
        self.build = build
        self.fd = bool(sec.fd)
        self.proto = fp.protocol(2 if self.fd else 1)
        self.n = build.n
        # calibration (amrd.calibration): the measured node per segment, raw <-> calibrated in read()/write()
        self.cal = calibration.from_build(build)
        self._cal_active = not self.cal.identity
        self.node_ids = list(self.cal.node_ids)
        self._node_index = {nid: i for i, nid in enumerate(self.node_ids)}
        # wheel k -> (axis, slot)
        slots = []
        used = [0] * build.n
        for j in build.wheel_axis:
            slots.append((int(j), used[j]))
            used[j] += 1
        self.wheel_slots = slots
        self.n_wheels_of = used
        self._bus = bus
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
        self.rx_budget_s = sec.rx_budget / build.rate_hz
        self.rx_overload_ticks = sec.rx_overload_ticks
        self.foreign_hold = sec.foreign_master_hold_s
        n, nw = build.n, build.n_w
        self.phi = np.full(n, np.nan)
        self.phi_dot = np.full(n, np.nan)
        self.rho = np.full(nw, np.nan)
        self.rho_dot = np.full(nw, np.nan)
        self.pitch = ["unknown"] * n
        self.node_state = ["unknown"] * n
        self.node_faults = [fp.Fault.NONE] * n
        self.node_error = [0] * n
        self.node_version = [None] * n
        self.last_fb = np.full(n, -math.inf)
        self.last_hb = np.full(n, -math.inf)
        self._counter = [0] * n
        self._bus_off = False
        # Syncs sent: their count and the send wall time (time.time()) of the last fb_syncs + 2 (a ring);
        # per node the index of the last Sync its Feedback answered (-1: none)
        self._syncs = 0
        self._sync_ring = [0.0] * (self.fb_syncs + 2)
        self._fb_sync = [-1] * n
        self._wall = 0.0  # time.time() at the start of the current read
        self._ts_offset = None  # backend timestamp -> wall clock (None: not seen yet)
        self._budget_lag = None  # age of the newest frame read at the last tick whose budget ran out [s]
        self._rx_behind = 0  # consecutive ticks whose drain could not keep up
        self._estop_sent_t = -math.inf  # daemon clock of the last EStop assertion sent
        self._foreign = ForeignWatch(self.foreign_hold, n)
        self._events: list = []
        self._last_event: dict = {}
        self.counters = {
            "tx_frames": 0, "rx_frames": 0, "tx_errors": 0, "error_frames": 0, "bus_off": 0,
            "decode_errors": 0, "unknown_frames": 0, "short_frames": 0, "encode_errors": 0,
            "foreign_frames": 0, "rx_overflow": 0, "foreign_master_frames": 0, "own_echo_frames": 0,
            "rx_stale_frames": 0, "rx_behind_budget": 0,
        }
        self._txa = TxAccount(self.counters, self.tx_limit, self.tx_rate_limit, self.tx_window)
        self.max_rx_per_read = _MAX_RX_PER_READ
        self.min_rx_per_read = 64 + 8 * n  # always drained before the budget may stop a read (a preempted
        # read still takes a whole tick's traffic of this build; the budget only cuts a flood)
        t = FastTables(self.proto, self.fd, self.node_ids, self.wheel_slots, n)
        self._tx_cmd, self._tx_sync, self._tx_high = t.tx_cmd, t.tx_sync, t.tx_high
        self._slot, self._idle_sync, self._idle_high = t.slot, t.idle_sync, t.idle_high
        self._rx, self._other_nodes = t.rx, t.other_nodes
        self._state_names: dict = {}
        self._node_bad = [False] * n  # node state FAULT/ESTOP, protocol version or latched faults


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
        self._foreign.echo = bus_may_echo(self._bus)
        self._trace.attach(self._bus, self._chan or self.build.can.channel)
        self._txa.opened(now)
        self.last_fb[:] = now
        self.last_hb[:] = now

    def close(self) -> None:
        self._trace.close()
        if self._own_bus and self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception:
                pass
        self._bus = None

    # ------------------------------------------------------------ helpers
    def _event(self, now, kind, msg, detail=None, force=False, every=1.0):
        last = self._last_event.get(kind)
        if force or last is None or now - last >= every:
            self._last_event[kind] = now
            self._events.append((kind, msg, detail or {}))

    def _due(self, now, kind, every=1.0) -> bool:
        """Whether an event of `kind` may be reported now (at most one per `every` s): lets a hot
        path skip formatting a message that would be dropped."""
        last = self._last_event.get(kind)
        return last is None or now - last >= every

    @property
    def _echo(self) -> bool:
        """Whether the bus may return this socket's own frames (set at open(); tests set it)."""
        return self._foreign.echo

    @_echo.setter
    def _echo(self, v: bool) -> None:
        self._foreign.echo = bool(v)

    # ------------------------------------------------------------ BusPort
    def estop(self, now: float = 0.0) -> None:
        """Assert the e-stop: at once, then repeated every fp.ESTOP_REPEAT_S (the DBC's cycle time, 100 ms)
        however often it is called (the daemon calls it every tick in ESTOP). Half a period of tolerance so
        that a 100 Hz loop repeats every 10th tick, not every 11th."""
        if self._bus is not None and now - self._estop_sent_t >= fp.ESTOP_REPEAT_S - 0.5 / self.build.rate_hz:
            if self._send_msg(fp.EStop(True), now):
                self._estop_sent_t = now

    def release_estop(self, now: float = 0.0) -> None:
        self._estop_sent_t = -math.inf  # the next assertion goes out at once
        if self._bus is not None:
            self._send_msg(fp.EStop(False), now)

    def reset(self, now: float = 0.0) -> None:
        self._estop_sent_t = -math.inf
        if self._bus is not None:
            self._send_msg(fp.EStop(False), now)
            self._send_msg(fp.Reset(0, fp.ResetAction.CLEAR_FAULTS), now)
        self._bus_off = False

    def read(self, now: float) -> BusReading:
        bus = self._bus
        if bus is not None:
            self._drain(bus, now)
        faults = self._faults(now)
        events, self._events = self._events, []
        if self._cal_active:
            c = self.cal
            phi, phi_dot, rho, rho_dot = c.phi(self.phi), c.phi_dot(self.phi_dot), c.wheel(self.rho), c.wheel(self.rho_dot)
        else:
            phi, phi_dot, rho, rho_dot = self.phi.copy(), self.phi_dot.copy(), self.rho.copy(), self.rho_dot.copy()
        return BusReading(
            phi=phi, phi_dot=phi_dot, rho=rho, rho_dot=rho_dot,
            pitch=list(self.pitch), feedback_age=now - self.last_fb, node_state=list(self.node_state),
            faults=faults, events=events, counters=dict(self.counters),
        )


    def node_table(self, now: float) -> list[dict]:
        """What the link knows of each segment's node (read-only; the status document's `nodes`, amrctl nodes):
        id, segment (1-based), bus channel, state, protocol version and heartbeat age (None before the first
        heartbeat), feedback age (None before the first Feedback), error code and latched fault names."""
        sec = self.build.can
        where = {k: b["channel"] for b in (sec.buses or []) for k in b["nodes"]}
        rows = []
        for i, nid in enumerate(self.node_ids):
            heard = self.node_version[i] is not None
            fb = float(now - self.last_fb[i]) if math.isfinite(self.phi[i]) else math.inf  # NaN: never a Feedback
            rows.append({"node": int(nid), "segment": i + 1, "bus": where.get(nid, self._chan or sec.channel),
                         "state": self.node_state[i], "protocol_version": self.node_version[i],
                         "heartbeat_age_s": round(float(now - self.last_hb[i]), 4) if heard else None,
                         "feedback_age_s": round(fb, 4) if math.isfinite(fb) else None,
                         "error_code": int(self.node_error[i]),
                         "faults": fault_names(self.node_faults[i]) if self.node_faults[i] else ""})
        return rows

    def _update_bad(self, i) -> None:
        v = self.node_version[i]
        self._node_bad[i] = bool(self.node_state[i] in ("FAULT", "ESTOP") or (v is not None and v != self.proto.PROTOCOL_VERSION)
                                 or self.node_faults[i] & fp.LATCHED_FAULTS)

    def _faults(self, now) -> list[str]:
        newest = self._syncs - 1  # index of the last Sync sent
        k = self.fb_syncs
        txa, foreign = self._txa, self._foreign
        tx_rate_bad = self.counters["tx_errors"] > 0 and txa.rate_bad(now)
        if (self._bus is not None and not self._bus_off and txa.consecutive < self.tx_limit and not tx_rate_bad
                and self._rx_behind < self.rx_overload_ticks and now - foreign.master_t > self.foreign_hold
                and now - foreign.estop_t > self.foreign_hold
                and not any(self._node_bad) and now - min(self.last_hb.tolist()) <= self.hb_timeout
                and newest - min(self._fb_sync) <= k):
            return []  # the common case: nothing to name (the loop below would find nothing)
        out = []
        if self._bus is None:
            out.append("can_closed")
        if self._bus_off:
            out.append("can_bus_off")
        if txa.stuck():
            out.append("can_tx")
        if tx_rate_bad:
            out.append("can_tx_rate")
        if self._rx_behind >= self.rx_overload_ticks:
            out.append("can_rx_overload")
        if foreign.master_active(now):
            out.append("can_foreign_master")
        if foreign.estop_active(now):
            out.append("can_foreign_estop")
        for i, nid in enumerate(self.node_ids):
            if now - self.last_hb[i] > self.hb_timeout:
                out.append(f"node{nid}_heartbeat")
            if newest - self._fb_sync[i] > k:
                out.append(f"node{nid}_feedback")
            st = self.node_state[i]
            if st in ("FAULT", "ESTOP"):
                out.append(f"node{nid}_{st.lower()}")
            v = self.node_version[i]
            if v is not None and v != self.proto.PROTOCOL_VERSION:
                out.append(f"node{nid}_protocol_version")
            lf = self.node_faults[i] & fp.LATCHED_FAULTS
            if lf:
                out.append(f"node{nid}_faults:{fault_names(lf)}")
        return out

