"""The receive half of CanLink: draining the bus each tick and decoding what it holds.

Owns: the drain (every frame waiting, taken through the bus's reader, amrd/io/can/fastrx.py; bounded
by the wall-time budget `can.rx_budget` x the period after min_rx_per_read frames; a backlog after a
host stall that the drain works off vs a flood it cannot keep up with: can_rx_overload), frame timestamps -> the host's wall clock, the hot path for
this build's node frames (inline in the drain: the table's lean decoder, amrd/io/can/rxcodec.py, state
updated in place; the same meaning as the general path, tests/unit/amrd/test_can_rx_equivalence.py), the
general path for every other frame (error frames / bus-off, unknown, short, foreign, host frames), and the answered-Sync
bookkeeping that makes feedback freshness a count of Syncs: each Feedback placed on the Sync its Counter names
(amrd/io/can/shared.py, SyncLedger; amrd/io/can/link.py).

The feedback age (`feedback_age`, a Ring; the daemon's timing `feedback_age_us`): per read that took a frame,
how old the last frame it took was when the read began (time.time() at the read's start minus the frame's
wall-clock stamp). The nodes answer a Sync with their Feedback at once, so on one bus the last frame of a
read is the newest Feedback (or a Heartbeat a node's timer sent after it: younger), the age of the nodes'
state the tick acts on. On several buses (amrd.io.can.multi, round-robin) it is the newest of the bus read
last. One store per read, after the drain: nothing per frame.

CanReceiver holds what the nodes last reported (raw joint and wheel values, pitch, state, faults, version,
the time of their last Feedback / Heartbeat), the per-node counters (amrd.io.can.shared.NODE_COUNTER_NAMES:
list items incremented in place, no other work per frame) and the state of the drain. What it shares with the transmit
half is passed in: the Sync ledger (which Syncs each Feedback answers), the event sink, the own-echo record
(amrd.io.can.guard.ForeignWatch) and the trace.
"""
from __future__ import annotations

import functools
import math
import time

import numpy as np

import firmware_protocol as fp

from amrd.io.can.guard import ForeignWatch
from amrd.io.can.bus import one_line
from amrd.io.can.shared import HEARTBEAT_GAP, EventSink, SyncLedger
from amrd.io.can.fastrx import RxFrame
from amrd.io.can.tables import FEEDBACK, HEARTBEAT, WHEELS, FastTables
from amrd.io.can.trace import CanTrace
from amrd.runtime.loop import Ring

# SocketCAN error-class bits (linux/can/error.h), in the arbitration id of an error frame
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
# data[1] of a controller-problem error frame (CAN_ERR_CRTL)
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

_PITCH = {fp.PitchState.GROUNDED: "grounded", fp.PitchState.LIFTING: "lifting",
          fp.PitchState.LIFTED: "lifted", fp.PitchState.GROUNDING: "grounding"}

_PITCH_NAME = {int(k): v for k, v in _PITCH.items()}

#: messages only a master (this daemon) sends
_HOST_TYPES = (fp.Sync, fp.Command, fp.EStop, fp.Reset, fp.SyncCommand, fp.CommandHigh)
#: a backend timestamp within this of time.time() is on the host's wall clock
_SAME_CLOCK_S = 60.0


#: hard bound on the frames of one read (the wall-time budget is the real bound)
MAX_RX_PER_READ = 100_000


class CanReceiver:
    """read()'s work: drain(bus, now) and the frame handlers it calls. `wheel_slots`: wheel k -> (axis, slot);
    `rx_budget_s`: the wall time a drain may take once min_rx_per_read frames are read; `fb_timeout`: a frame
    older than this makes the tick behind; `rx_overload_ticks`: behind ticks in a row that are can_rx_overload."""

    def __init__(self, proto, node_ids: list, wheel_slots: list, tables: FastTables, ledger: SyncLedger,
                 sink: EventSink, foreign: ForeignWatch, trace: CanTrace, rx_budget_s: float, fb_timeout: float,
                 rx_overload_ticks: int):
        n, nw = len(node_ids), len(wheel_slots)
        self.proto = proto
        self.fd = bool(getattr(proto, "FD", False))
        self.node_ids = list(node_ids)
        self._node_index = {nid: i for i, nid in enumerate(self.node_ids)}
        self.wheel_slots = list(wheel_slots)
        self._rx, self._other_nodes = tables.rx, tables.other_nodes
        self.ledger = ledger
        self.sink = sink
        self.counters = sink.counters
        self._foreign = foreign
        self._trace = trace
        self.rx_budget_s = rx_budget_s
        self.fb_timeout = fb_timeout
        self.rx_overload_ticks = rx_overload_ticks
        self.max_rx_per_read = MAX_RX_PER_READ
        self.min_rx_per_read = 64 + 8 * n  # always drained before the budget may stop a read (a preempted
        # read still takes a whole tick's traffic of this build; the budget only cuts a flood)
        # what the nodes reported, raw (the link calibrates it in read())
        self.phi = np.full(n, np.nan)
        self.phi_dot = np.full(n, np.nan)
        self.rho = np.full(nw, np.nan)
        self.rho_dot = np.full(nw, np.nan)
        self.pitch = ["unknown"] * n
        self.node_state = ["unknown"] * n
        self.node_faults = [fp.Fault.NONE] * n
        self.node_error = [0] * n
        self.node_version = [None] * n
        self.node_bad = [False] * n  # node state FAULT/ESTOP, protocol version or latched faults
        self.last_fb = np.full(n, -math.inf)
        self.last_hb = np.full(n, -math.inf)
        # per-node counters (amrd.io.can.shared.NODE_COUNTER_NAMES; missed_syncs is the ledger's)
        self.feedback_frames = [0] * n
        self.bad_frames = [0] * n
        self.heartbeat_gaps = [0] * n
        self.fault_reports = [0] * n
        self.error_reports = [0] * n
        self.hb_frame_t = [math.inf] * n  # wall time of the node's last Heartbeat frame (inf: none yet)
        self.hb_gap_s = HEARTBEAT_GAP * proto.HEARTBEAT_PERIOD_S
        self.bus_off = False  # a controller reported bus-off (until the link's reset())
        # the channels (None: the one bus) whose controller is bus-off / error-passive, by error frames or the
        # backend's bus state (until it reports error-active again, or the link's reset())
        self.off: set = set()
        self.passive: set = set()
        self.by_channel = False  # several buses (the link sets it): the state is per frame channel
        self.rx_behind = 0  # consecutive ticks whose drain could not keep up
        self._wall = 0.0  # time.time() at the start of the current read
        self._ts_offset = None  # backend timestamp -> wall clock (None: not seen yet)
        self._budget_lag = None  # age of the newest frame read at the last tick whose budget ran out [s]
        # per read that took a frame: the age of the last frame it took when the read began [s] (one store per
        # read, in _read_done; the daemon's timing `feedback_age_us`)
        self.feedback_age = Ring()
        self._state_names: dict = {}
        self._event, self._due = sink.event, sink.due

    def started(self, now: float) -> None:
        """The bus is open: every node's Feedback and Heartbeat are due from `now`."""
        self.last_fb[:] = now
        self.last_hb[:] = now

    def _update_bad(self, i) -> None:
        v = self.node_version[i]
        self.node_bad[i] = bool(self.node_state[i] in ("FAULT", "ESTOP") or (v is not None and v != self.proto.PROTOCOL_VERSION)
                                or self.node_faults[i] & fp.LATCHED_FAULTS)

    def drain(self, bus, now: float, take=None) -> None:
        """Every frame waiting, until the queue is empty or (after min_rx_per_read frames) the
        wall-time budget is spent; `take()`: the next frame or None (amrd.io.can.fastrx.reader; None:
        bus.recv(timeout=0.0)). A tick
        is behind when the budget ran out first or the newest frame read was already older than
        the feedback timeout; rx_overload_ticks of them in a row are can_rx_overload.

        This build's Feedback / WheelFeedback / Heartbeat (standard data frames of the table's length that
        decode in range) take the hot path inline: one dict look-up (id -> kind, node slot, length, lean
        decoder, value positions: amrd.io.can.tables), the lean decoder (amrd.io.can.rxcodec), the node's state
        updated in place, the answered Sync marked (the usual case inline: a Feedback stamped after the last Sync
        with that Sync's counter); the frames of the read are counted once at its end.
        Everything else takes `_on_frame`."""
        if take is None:
            take = functools.partial(bus.recv, 0.0)
        rx_get = self._rx.get
        clock = time.perf_counter
        deadline = clock() + self.rx_budget_s
        self._wall = wall = time.time()
        behind = False
        t_last = None
        floor = self.min_rx_per_read
        classic = not self.fd
        hot = self._trace.logger is None  # a trace logs every frame: the general path
        same_clock = self._ts_offset == 0.0  # the backend stamps on the host's wall clock (known after a frame)
        plain = RxFrame  # the fast readers' standard-id data frame (no error / remote / extended flag by class)
        phi, phi_dot, rho, rho_dot = self.phi, self.phi_dot, self.rho, self.rho_dot
        pitch, node_faults, feedback_frames, last_fb = self.pitch, self.node_faults, self.feedback_frames, self.last_fb
        pitch_name = _PITCH_NAME
        # the answered-Sync mark (SyncLedger.answer's usual case, inline): a Feedback stamped after the last
        # Sync with its counter answers it; anything else asks the ledger (a node reporting FAULT / ESTOP holds
        # its last Command, so its counter names no Sync: placed by its stamp)
        led = self.ledger
        answered = led.answered
        s1 = led.count - 1
        t_s1 = led.ring[s1 % len(led.ring)] if s1 >= 0 else math.inf
        c_s1 = led.counter()
        answer = led.answer
        node_bad = self.node_bad
        decoded = 0  # frames of the hot path (rx_frames, added at the end of the read)
        try:
            for count in range(self.max_rx_per_read):
                try:
                    m = take()
                except Exception as e:  # whatever a backend raises: counted, the rest waits for the next tick
                    self.counters["decode_errors"] += 1
                    self._event(now, "can_rx_error", f"CAN receive failed: {type(e).__name__}: {one_line(e)}")
                    break
                if m is None:
                    break
                ts = m.timestamp
                if ts and ts < wall and same_clock:
                    t_last = tf = ts
                else:
                    t_last = tf = self._frame_wall(m, wall)
                    same_clock = self._ts_offset == 0.0
                fast = rx_get(m.arbitration_id)
                v = None
                if (fast is not None and hot and (type(m) is plain or not (
                        m.is_error_frame or m.is_remote_frame or m.is_extended_id)) and not (m.is_fd and classic)):
                    kind, i, length, dec, extra = fast
                    data = m.data
                    if m.dlc == length and len(data) == length:
                        v = dec(data)  # bytes or python-can's bytearray; None: out of range (the general path reports it)
                if v is None:
                    self._on_frame(m, now, tf)
                else:
                    decoded += 1
                    if kind != HEARTBEAT:  # Feedback (either protocol) / WheelFeedback
                        if kind != WHEELS:  # the joint: (Yaw, YawRate, Pitch, fault-flag word)
                            phi[i] = v[0]
                            phi_dot[i] = v[1]
                            pitch[i] = pitch_name.get(v[2], "unknown")
                            faults = 0
                            w = v[3]
                            if w:  # the usual Feedback: no fault flag set
                                for k, bit in extra[0]:
                                    faults |= ((w >> k) & 1) << bit
                            if faults != node_faults[i]:
                                self._new_faults(i, faults)
                            feedback_frames[i] += 1
                            last_fb[i] = now
                            if answered[i] < s1:  # v[4]: the Counter (amrd.io.can.rxcodec.COUNTER)
                                if v[4] == c_s1 and t_s1 <= tf:
                                    answered[i] = s1
                                else:
                                    answer(i, tf, None if node_bad[i] else v[4])
                        if kind != FEEDBACK:  # the wheels: WheelFeedback, or protocol 2's Feedback
                            o = extra[1]
                            for k, slot in extra[2]:
                                rho[k] = v[o + 1] if slot else v[o]
                                rho_dot[k] = v[o + 3] if slot else v[o + 2]
                    else:
                        self._on_heartbeat(i, v, extra, now, tf)
                if count >= floor and clock() > deadline:
                    behind = self._falling_behind(wall, t_last)
                    break
            else:
                behind = self._falling_behind(wall, t_last)
        finally:
            self.counters["rx_frames"] += decoded
        self._read_done(now, wall, t_last, behind)

    def _read_done(self, now: float, wall: float, t_last, behind: bool) -> None:
        """After a read: a tick is behind when the drain's budget ran out first (`behind`) or the newest frame
        read (`t_last`, wall clock) was already older than the feedback timeout; rx_overload_ticks of them in a
        row are can_rx_overload (one event). The newest frame's age at the read's start (`wall - t_last`, never
        negative: a stamp is never later than the read) goes into `feedback_age`: one sample per read that
        took a frame, none for an empty read."""
        if not behind:
            self._budget_lag = None
        if t_last is not None:
            age = wall - t_last
            self.feedback_age.add(age)
            if age > self.fb_timeout:
                self.counters["rx_stale_frames"] += 1
                behind = True
        if behind:
            self.counters["rx_overflow"] += 1
            self.rx_behind += 1
            if self.rx_behind == self.rx_overload_ticks:
                self._event(now, "can_rx_overload",
                            f"CAN receive cannot keep up: {self.rx_behind} ticks in a row with frames left after "
                            f"the {self.rx_budget_s * 1e3:.2f} ms budget or older than {self.fb_timeout:g} s",
                            {"ticks": self.rx_behind, "rx_frames": self.counters["rx_frames"]}, force=True)
        else:
            self.rx_behind = 0

    def _falling_behind(self, wall: float, t_last) -> bool:
        """The budget ran out with frames left. A backlog (after the host stalled the loop) is worked off
        when the newest frame read gets younger from one such tick to the next: not behind. A flood the
        drain cannot keep up with makes it older (or no younger): behind."""
        self.counters["rx_behind_budget"] += 1
        lag = wall - t_last if t_last is not None else 0.0
        prev, self._budget_lag = self._budget_lag, lag
        return prev is None or lag >= prev - 1e-4

    def _frame_wall(self, m, wall: float) -> float:
        """The frame's time on the host's wall clock: its own stamp (a backend on another clock
        through the smallest offset seen), never later than the read; the read time without one."""
        ts = m.timestamp
        if not ts:
            return wall
        off = self._ts_offset
        if off is None:
            off = self._ts_offset = 0.0 if abs(wall - ts) < _SAME_CLOCK_S else wall - ts
        elif off and wall - ts < off:
            off = self._ts_offset = wall - ts
        tf = ts + off
        return tf if tf < wall else wall

    def _on_heartbeat(self, i: int, v: list, extra: tuple, now: float, tf: float) -> None:
        """Node i's Heartbeat (decoded values `v`, positions `extra`): state, error code, protocol version and
        the heartbeat gap."""
        ist, ierr, iver = extra
        code = v[ist]
        st = self._state_names.get(code)
        if st is None:
            st = self._state_names[code] = fp.NodeState(code).name
        changed = st != self.node_state[i]
        if changed:
            self._event(now, f"node{self.node_ids[i]}_state", f"node {self.node_ids[i]}: {self.node_state[i]} -> {st}",
                        {"node": self.node_ids[i], "state": st, "error_code": int(v[ierr])}, force=True)
            self.node_state[i] = st
        err = int(v[ierr])
        if err != self.node_error[i]:
            if err:
                self.error_reports[i] += 1
            self.node_error[i] = err
        ver = int(v[iver])
        if ver != self.node_version[i]:
            self.node_version[i] = ver
            changed = True
        if changed:  # node_bad follows state, version and faults (a fault change updates it where it happens)
            self._update_bad(i)
        if tf - self.hb_frame_t[i] > self.hb_gap_s:
            self.heartbeat_gaps[i] += 1
        self.hb_frame_t[i] = tf
        self.last_hb[i] = now

    def _new_faults(self, i: int, faults: int) -> None:
        """Node i's Feedback reports fault bits `faults` (other than its last): a raised bit is a fault report."""
        if faults & ~int(self.node_faults[i]):
            self.fault_reports[i] += 1
        self.node_faults[i] = fp.Fault(faults)
        self._update_bad(i)

    def _take_feedback(self, i: int, msg, now: float, tf) -> None:
        """Node i's yaw, pitch and faults from a decoded Feedback (either protocol)."""
        self.phi[i] = msg.yaw
        self.phi_dot[i] = msg.yaw_rate
        self.pitch[i] = _PITCH.get(msg.pitch, "unknown")
        self._new_faults(i, int(msg.faults))
        self.feedback_frames[i] += 1
        self.last_fb[i] = now
        self.ledger.answer(i, self._wall if tf is None else tf, None if self.node_bad[i] else int(msg.counter))

    def _take_wheels(self, i: int, msg) -> None:
        """The wheels on node i's axis from a decoded WheelFeedback / FeedbackFD."""
        for k, (j, slot) in enumerate(self.wheel_slots):
            if j == i:
                self.rho[k] = msg.wheel_angle[slot]
                self.rho_dot[k] = msg.wheel_rate[slot]

    def _on_frame(self, m, now, tf=None):
        self.counters["rx_frames"] += 1
        trace = self._trace
        if trace.logger is not None:
            trace.received(m)
        if m.is_error_frame:
            self._on_error_frame(m, now)
            return
        arb = m.arbitration_id
        p = self.proto
        fd_bad = m.is_fd and not self.fd  # an FD frame on a classic link is not the protocol's
        if not (m.is_remote_frame or fd_bad or m.is_extended_id) and p.frame_kind(arb) is None:
            # an id outside the protocol (the bulk of a flood): counted without building an exception
            self.counters["decode_errors"] += 1
            self.counters["unknown_frames"] += 1
            if self._due(now, "can_bad_frame"):
                self._event(now, "can_bad_frame", f"undecodable CAN frame: decode: unknown arbitration id 0x{arb:X}",
                            {"kind": "unknown_id"})
            return
        other = self._other_nodes.get(arb)
        if other is not None and m.dlc == other[1] and len(m.data) == other[1] and not (
                m.is_remote_frame or fd_bad or m.is_extended_id):
            self.counters["foreign_frames"] += 1
            if self._due(now, "can_foreign_frame"):
                self._event(now, "can_foreign_frame", f"unexpected frame {other[0]} on the bus")
            return
        try:
            msg = p.from_can_message(m)
        except fp.ProtocolError as e:
            self.counters["decode_errors"] += 1
            mine = None if m.is_extended_id else self._rx.get(arb)
            if mine is not None:  # one of this build's node ids: the node's (or its connector's) bad frame
                self.bad_frames[mine[1]] += 1
            kind = getattr(e, "kind", "")
            if kind == "unknown_id":
                self.counters["unknown_frames"] += 1
            elif kind == "length":
                self.counters["short_frames"] += 1
            self._event(now, "can_bad_frame", f"undecodable CAN frame: {e}", {"kind": kind})
            if arb == p.ESTOP_ID and kind == "length":
                self._foreign_frame(m, fp.EStop(True), now)  # the nodes take any frame on this id as an e-stop
            return
        if isinstance(msg, _HOST_TYPES):
            if not self._foreign_frame(m, msg, now):
                self.counters["foreign_frames"] += 1
            return
        i = self._node_index.get(getattr(msg, "node", None))
        if isinstance(msg, fp.Feedback) and i is not None:
            self._take_feedback(i, msg, now, tf)
        elif isinstance(msg, fp.FeedbackFD) and i is not None:  # protocol 2: Feedback + WheelFeedback in one
            self._take_wheels(i, msg)
            self._take_feedback(i, msg, now, tf)
        elif isinstance(msg, fp.WheelFeedback) and i is not None:
            self._take_wheels(i, msg)
        elif isinstance(msg, fp.Heartbeat) and i is not None:
            st = fp.NodeState(msg.state).name
            if st != self.node_state[i]:
                self._event(now, f"node{self.node_ids[i]}_state", f"node {self.node_ids[i]}: {self.node_state[i]} -> {st}",
                            {"node": self.node_ids[i], "state": st, "error_code": int(msg.error_code)}, force=True)
            self.node_state[i] = st
            err = int(msg.error_code)
            if err and err != self.node_error[i]:
                self.error_reports[i] += 1
            self.node_error[i] = err
            self.node_version[i] = int(msg.protocol_version)
            self._update_bad(i)
            t = self._wall if tf is None else tf
            if t - self.hb_frame_t[i] > self.hb_gap_s:
                self.heartbeat_gaps[i] += 1
            self.hb_frame_t[i] = t
            self.last_hb[i] = now
        else:
            # a node id not in this build
            self.counters["foreign_frames"] += 1
            self._event(now, "can_foreign_frame", f"unexpected frame {type(msg).__name__} on the bus")


    def _on_error_frame(self, m, now: float) -> None:
        """A controller's error frame (SocketCAN error class in the id, details in the data): bus-off,
        error-passive and back to error-active change the bus's state; the rest is counted."""
        self.counters["error_frames"] += 1
        cls = int(m.arbitration_id)
        ch = m.channel
        on = f" on {ch}" if ch else ""  # several buses (can.buses): which one
        key = ch if self.by_channel else None
        crtl = m.data[1] if cls & CAN_ERR_CRTL and len(m.data) > 1 else 0
        if cls & CAN_ERR_BUSOFF:
            self.counters["bus_off"] += 1
            if not self.bus_off:
                self._event(now, "can_bus_off", f"CAN controller is bus-off{on}", {"channel": ch}, force=True)
            self.bus_off = True
            self.off.add(key)
        elif cls & CAN_ERR_RESTARTED:
            self.passive.discard(key)
            self._event(now, "can_restarted", f"CAN controller restarted after bus-off{on}", {"channel": ch},
                        force=True)
        elif crtl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            self.set_passive(key, True, now, ch)
        elif crtl & CAN_ERR_CRTL_ACTIVE:
            self.set_passive(key, False, now, ch)
        else:
            self._event(now, "can_error_frame", f"CAN error frame class 0x{cls:03X}{on}",
                        {"error_frames": self.counters["error_frames"], "channel": ch})

    def set_passive(self, key, passive: bool, now: float, ch=None) -> None:
        """The controller of bus `key` (its channel; None: the one bus) is error-passive (True) or error-active
        again (False); `ch`: the channel the messages name."""
        ch = key if ch is None else ch
        on = f" on {ch}" if ch else ""
        if passive and key not in self.passive:
            self.passive.add(key)
            self._event(now, "can_bus_passive", f"CAN controller is error-passive{on}: bus errors beyond the "
                        f"error-active limit (cable, termination, bit rate or a node)", {"channel": ch}, force=True)
        elif not passive and key in self.passive:
            self.passive.discard(key)
            self._event(now, "can_bus_active", f"CAN controller is error-active again{on}", {"channel": ch}, force=True)

    def _foreign_frame(self, m, msg, now: float) -> bool:
        """A valid host frame: True when it is this link's own echo (amrd.io.can.guard.ForeignWatch)."""
        return self._foreign.host_frame(m, msg, now, self.counters, self._event, self._due)
