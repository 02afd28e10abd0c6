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
"""
from __future__ import annotations

import collections
import errno
import math
import socket
import time

import numpy as np

import can
import firmware_protocol as fp

from .. import calibration
from ..config import TRACE_SUFFIXES
from ..runtime.ports import ActuatorCommand, BusReading
from ..schema import ConfigError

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

_PITCH = {fp.PitchState.GROUNDED: "grounded", fp.PitchState.LIFTING: "lifting",
          fp.PitchState.LIFTED: "lifted", fp.PitchState.GROUNDING: "grounding"}

_PITCH_NAME = {int(k): v for k, v in _PITCH.items()}
_YAW_LIM = fp.signal_range("Command", "YawRate")
_WHEEL_LIM = fp.signal_range("Command", "WheelRate0")

#: messages only a master (this daemon) sends
_HOST_TYPES = (fp.Sync, fp.Command, fp.EStop, fp.Reset, fp.SyncCommand, fp.CommandHigh)
#: a backend timestamp within this of time.time() is on the host's wall clock
_SAME_CLOCK_S = 60.0
#: hard bound on the frames of one read (the wall-time budget is the real bound)
_MAX_RX_PER_READ = 100_000
_SOL_CAN_RAW, _CAN_RAW_RECV_OWN_MSGS = 101, 4  # linux/can/raw.h


class CanSetupError(ConfigError):
    """The CAN bus or the CAN trace cannot be used as configured; str() is one line naming the
    interface / file and what to change (amrd run exits 2 on it, like a configuration error)."""

    def __init__(self, what: str, msg: str):
        super().__init__([("", msg)], what)


def open_bus(section: dict, interface: str | None = None, channel: str | None = None) -> can.BusABC:
    """A python-can bus from the build's `can` section (overrides from the command line).
    Raises CanSetupError (one line, the fix named) when the interface cannot be opened."""
    iface = interface or section["interface"]
    chan = channel or section["channel"]
    if iface == "udp_multicast":
        raise CanSetupError("can.interface", "udp_multicast is not allowed (it leaves the machine); use virtual or socketcan")
    kw = {}
    if iface not in ("socketcan", "virtual"):
        kw["bitrate"] = section["bitrate"]  # socketcan: the bitrate is set by networkd / ip link
    if section.get("fd"):
        kw["fd"] = True  # socketcan: CAN_RAW_FD_FRAMES; the data bit rate is the interface's (ip link ... dbitrate)
        if iface == "virtual":
            kw["protocol"] = can.CanProtocol.CAN_FD
        elif iface != "socketcan":
            kw["data_bitrate"] = section["data_bitrate"]
    try:
        return can.Bus(interface=iface, channel=chan, **kw)
    except OSError as e:
        raise CanSetupError(f"CAN {iface}:{chan}", _os_error_fix(e, iface, chan)) from None
    except (can.CanInterfaceNotImplementedError, ImportError) as e:
        raise CanSetupError(f"CAN {iface}:{chan}", f"python-can interface {iface!r} is not available here ({_one_line(e)}): "
                            f"set can.interface / --can-interface to socketcan or virtual") from None
    except (can.CanError, ValueError, TypeError) as e:
        raise CanSetupError(f"CAN {iface}:{chan}", f"cannot open the bus ({type(e).__name__}: {_one_line(e)}): check "
                            f"can.interface / can.channel (--can-interface, --can-channel)") from None


def _one_line(e: BaseException, limit: int = 200) -> str:
    s = " ".join(str(e).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _os_error_fix(e: OSError, iface: str, chan: str) -> str:
    """One line for an OSError from opening a bus: what is missing and the command that fixes it."""
    code = e.errno
    why = e.strerror or _one_line(e)
    if code in (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT) and iface == "socketcan":
        return (f"this kernel has no SocketCAN ({why}): load the CAN modules (`sudo modprobe can-raw`; "
                f"`sudo modprobe vcan` for a virtual vcan bus) or run with --can-interface virtual")
    if code == errno.ENODEV:
        return (f"no CAN network interface {chan!r} ({why}): check --can-channel (`ip link show type can`), "
                f"add a vcan (`ip link add dev {chan} type vcan`) or use --can-interface virtual")
    if code == errno.ENETDOWN:
        return f"CAN interface {chan!r} is down ({why}): `sudo ip link set {chan} up` (type can bitrate N for a real bus)"
    if code in (errno.EPERM, errno.EACCES):
        return f"not permitted to open {chan!r} ({why}): run as a user allowed to use {iface}"
    return f"cannot open the bus ({why}): check can.interface / can.channel or run with --can-interface virtual"


def _bus_may_echo(bus) -> bool:
    """Whether `bus` may return this socket's own sent frames (unknown: True)."""
    own = getattr(bus, "receive_own_messages", None)
    if isinstance(own, bool):
        return own
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        try:
            return bool(sock.getsockopt(_SOL_CAN_RAW, _CAN_RAW_RECV_OWN_MSGS))
        except OSError:
            return True
    return True


class CanLink:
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
        self._trace_path = trace if trace is not None else sec.trace
        self._logger = None
        self._trace_channel = str(sec.channel)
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
        self._t_open = None
        self._counter = [0] * n
        self._bus_off = False
        self._tx_consecutive = 0
        # send failures over the window: (now, sends, failures) cumulative, one snapshot per write(); the
        # first one is the last at or before the window's start
        self._tx_hist: collections.deque = collections.deque()
        # Syncs sent: their count and the send wall time (time.time()) of the last fb_syncs + 2 (a ring);
        # per node the index of the last Sync its Feedback answered (-1: none)
        self._syncs = 0
        self._sync_ring = [0.0] * (self.fb_syncs + 2)
        self._fb_sync = [-1] * n
        self._wall = 0.0  # time.time() at the start of the current read
        self._ts_offset = None  # backend timestamp -> wall clock (None: not seen yet)
        self._budget_lag = None  # age of the newest frame read at the last tick whose budget ran out [s]
        self._rx_behind = 0  # consecutive ticks whose drain could not keep up
        self._foreign_master_t = -math.inf  # daemon clock of the last foreign master / e-stop frame
        self._foreign_estop_t = -math.inf
        self._estop_sent_t = -math.inf  # daemon clock of the last EStop assertion sent
        self._echo = False  # the bus may return our own frames: keep `_sent` to recognise them
        self._sent: collections.deque = collections.deque(maxlen=3 * (n + 2))
        self._events: list = []
        self._last_event: dict = {}
        self.counters = {
            "tx_frames": 0, "rx_frames": 0, "tx_errors": 0, "error_frames": 0, "bus_off": 0,
            "decode_errors": 0, "unknown_frames": 0, "short_frames": 0, "encode_errors": 0,
            "foreign_frames": 0, "rx_overflow": 0, "foreign_master_frames": 0, "own_echo_frames": 0,
            "rx_stale_frames": 0, "rx_behind_budget": 0,
        }
        self.max_rx_per_read = _MAX_RX_PER_READ
        self.min_rx_per_read = 64 + 8 * n  # always drained before the budget may stop a read (a preempted
        # read still takes a whole tick's traffic of this build; the budget only cuts a flood)
        self._build_fast_tables()

    def _build_fast_tables(self) -> None:
        if self.fd:
            self._build_fd_tables()
        else:
            self._build_classic_tables()
        self._state_names: dict = {}
        self._node_bad = [False] * self.n  # node state FAULT/ESTOP, protocol version or latched faults

    def _build_fd_tables(self) -> None:
        """Protocol 2: the SyncCommand (and CommandHigh) encoders with every node's slot signal names,
        the compiled Feedback / Heartbeat decoders of this build's nodes, the other node ids' frames."""
        p = self.proto
        self._tx_cmd = None
        self._tx_sync = p.fast_encoder("SyncCommand")
        self._tx_high = p.fast_encoder("CommandHigh") if any(k in p.HIGH_NODES for k in self.node_ids) else None
        # per node: (index of its frame: 0 SyncCommand / 1 CommandHigh, its slot's signal names)
        self._slot = []
        for nid in self.node_ids:
            try:
                fid, names = p.slot_signals(nid)
            except fp.ProtocolError:
                self._slot.append(None)  # a node id the protocol cannot command: stays idle
                continue
            self._slot.append((0 if fid == p.SYNC_ID else 1, names))
        idle = {}
        for k in p.SYNC_NODES + p.HIGH_NODES:
            for field, name in p.slot_signals(k)[1].items():
                idle[name] = False if field in ("Enable", "Lift") else 0.0
        self._idle_sync = {k: v for k, v in idle.items() if int(k.rsplit("_", 1)[1]) in p.SYNC_NODES}
        self._idle_high = {k: v for k, v in idle.items() if int(k.rsplit("_", 1)[1]) in p.HIGH_NODES}
        wheels_of = [[] for _ in range(self.n)]
        for k, (j, slot) in enumerate(self.wheel_slots):
            wheels_of[j].append((k, slot))
        self._rx = {}
        for i, nid in enumerate(self.node_ids):
            for kind in ("Feedback", "Heartbeat"):
                try:
                    fid = p.frame_id(kind, nid)
                except fp.ProtocolError:
                    continue
                _, _, length, ix, dec = p.fast_decoder(fid)
                if kind == "Feedback":
                    bits = tuple((ix[name], bit) for name, bit in fp.codec._FAULT_BITS)
                    extra = (ix["Yaw"], ix["YawRate"], ix["Pitch"], bits, ix["WheelAngle0"], ix["WheelAngle1"],
                             ix["WheelRate0"], ix["WheelRate1"], tuple(wheels_of[i]))
                    kind = "FeedbackFD"
                else:
                    extra = (ix["State"], ix["ErrorCode"], ix["ProtocolVersion"])
                self._rx[fid] = (kind, i, length, dec, extra)
        self._other_nodes = {}
        for nid in range(1, p.MAX_NODES + 1):
            if nid in self._node_index:
                continue
            for kind in ("Feedback", "Heartbeat"):
                fid = p.frame_id(kind, nid)
                self._other_nodes[fid] = (kind, p.fast_decoder(fid)[2])

    def _build_classic_tables(self) -> None:
        """Per-build constants of the hot path (docs/performance.md): the compiled encoder of every
        node's Command and of Sync, and for every Feedback / WheelFeedback / Heartbeat id of this
        build's nodes (node index, payload length, signal positions, compiled decoder). Frames with
        any other id take the general path (from_can_message), so foreign, unknown and malformed
        frames are counted and reported exactly as before."""
        self._tx_cmd = []
        for nid in self.node_ids:
            try:
                self._tx_cmd.append(fp.fast_encoder("Command", nid))
            except fp.ProtocolError:
                self._tx_cmd.append(None)  # a node id the protocol has no Command for: general path
        self._tx_sync = fp.fast_encoder("Sync")
        wheels_of = [[] for _ in range(self.n)]
        for k, (j, slot) in enumerate(self.wheel_slots):
            wheels_of[j].append((k, slot))
        self._rx = {}
        for i, nid in enumerate(self.node_ids):
            for base, kind in ((fp.FEEDBACK_BASE, "Feedback"), (fp.WHEEL_FEEDBACK_BASE, "WheelFeedback"),
                               (fp.HEARTBEAT_BASE, "Heartbeat")):
                try:
                    fid = fp.frame_id(kind, nid)
                except fp.ProtocolError:
                    continue
                k2, node, length, ix, dec = fp.fast_decoder(fid)
                if kind == "Feedback":
                    bits = tuple((ix[name], bit) for name, bit in fp.codec._FAULT_BITS)
                    extra = (ix["Yaw"], ix["YawRate"], ix["Pitch"], bits)
                elif kind == "WheelFeedback":
                    extra = (ix["WheelAngle0"], ix["WheelAngle1"], ix["WheelRate0"], ix["WheelRate1"],
                             tuple(wheels_of[i]))
                else:
                    extra = (ix["State"], ix["ErrorCode"], ix["ProtocolVersion"])
                self._rx[fid] = (kind, i, length, dec, extra)
        # node frames of node ids not in this build (another robot's nodes, a flood): id -> (kind, length),
        # counted as foreign without decoding
        self._other_nodes = {}
        for nid in range(1, fp.MAX_NODES + 1):
            if nid in self._node_index:
                continue
            for kind in ("Feedback", "WheelFeedback", "Heartbeat"):
                try:
                    fid = fp.frame_id(kind, nid)
                except fp.ProtocolError:
                    continue
                self._other_nodes[fid] = (kind, fp.fast_decoder(fid)[2])

    # ------------------------------------------------------------ lifecycle
    def open(self, now: float) -> None:
        """Open the bus (unless given) and the trace. Raises CanSetupError (one line naming the
        interface or the file and the fix) when either cannot be used: a trace that was asked for
        and cannot be written refuses the start rather than running without it."""
        if self._trace_path:
            self._logger = _open_trace(self._trace_path)
        if self._bus is None:
            try:
                self._bus = open_bus(self.build.section("can"), self._iface, self._chan)
            except BaseException:
                self._close_trace()
                raise
        self._echo = _bus_may_echo(self._bus)
        self._trace_channel = _channel_name(self._bus, self._chan or self.build.can.channel)
        self._t_open = now
        self._tx_mark(now)
        self.last_fb[:] = now
        self.last_hb[:] = now

    def _close_trace(self) -> None:
        if self._logger is not None:
            try:
                self._logger.stop()
            except Exception:
                pass
            self._logger = None

    def close(self) -> None:
        self._close_trace()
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

    def _tx_mark(self, now: float) -> None:
        c = self.counters
        h = self._tx_hist
        snap = (now, c["tx_frames"] + c["tx_errors"], c["tx_errors"])
        if h and h[-1][0] == now:
            h[-1] = snap
        else:
            h.append(snap)
        lo = now - self.tx_window
        while len(h) > 1 and h[1][0] <= lo:
            h.popleft()

    def _tx_window(self) -> tuple[int, int]:
        """(sends, failures) since the first snapshot of the window."""
        c = self.counters
        sends, fails = c["tx_frames"] + c["tx_errors"], c["tx_errors"]
        if self._tx_hist:
            _, s0, f0 = self._tx_hist[0]
            sends, fails = sends - s0, fails - f0
        return sends, fails

    def _tx_rate_bad(self, now: float) -> bool:
        """More than can_tx_failure_rate of the sends of the last window failed, judged once the
        link has been open a whole window (so a short burst at start is not a rate)."""
        if self._t_open is None or now - self._t_open < self.tx_window:
            return False
        sends, fails = self._tx_window()
        return fails > 0 and fails > self.tx_rate_limit * sends

    def _send(self, arb: int, data: bytes, now: float) -> bool:
        m = can.Message(arbitration_id=arb, is_extended_id=False, dlc=len(data), is_fd=self.fd,
                        bitrate_switch=self.fd)
        m.data = data  # the immutable payload as is (no bytearray copy; a receiver's deepcopy shares it)
        try:
            self._bus.send(m, timeout=0.0)
        except Exception as e:  # whatever a backend raises is a failed send, never the loop's problem
            self.counters["tx_errors"] += 1
            self._tx_consecutive += 1
            if self._due(now, "can_tx_error"):
                sends, fails = self._tx_window()
                self._event(now, "can_tx_error", f"CAN send failed: {type(e).__name__}: {_one_line(e)} "
                            f"({fails} of {sends} sends failed in the last {self.tx_window:g} s)",
                            {"tx_errors": self.counters["tx_errors"], "window_sends": sends, "window_failures": fails})
            return False
        self._tx_consecutive = 0
        self.counters["tx_frames"] += 1
        if self._echo:
            self._sent.append((arb, bytes(data)))
        if self._logger is not None:
            m.timestamp = time.time()
            m.is_rx = False  # a transmitted frame: ` T` / `Tx` in the trace, not ` R`
            m.channel = self._trace_channel
            try:
                self._logger.on_message_received(m)
            except Exception:
                pass
        return True

    def _send_msg(self, msg, now) -> bool:
        try:
            arb, data = self.proto.encode(msg)
        except fp.ProtocolError as e:
            self.counters["encode_errors"] += 1
            self._event(now, "can_encode_error", f"cannot encode {type(msg).__name__}: {e}")
            return False
        return self._send(arb, data, now)

    # ------------------------------------------------------------ BusPort
    def write(self, cmd: ActuatorCommand, tick: int, now: float) -> None:
        if self._bus is None:
            return
        if self.fd:
            self._write_fd(cmd, tick, now)
            return
        n = self.n
        wheels = [[0.0, 0.0] for _ in range(n)]
        wlo, whi = _WHEEL_LIM
        wheel_rate, yaw_rate = cmd.wheel_rate, cmd.yaw_rate
        if self._cal_active:
            wheel_rate = self.cal.wheel_cmd(np.asarray(wheel_rate, dtype=float))
            yaw_rate = self.cal.yaw_rate_cmd(np.asarray(yaw_rate, dtype=float))
        for k, r in enumerate(np.asarray(wheel_rate, dtype=float).tolist()):
            j, slot = self.wheel_slots[k]
            wheels[j][slot] = (wlo if r < wlo else whi if r > whi else r) if math.isfinite(r) else 0.0
        ylo, yhi = _YAW_LIM
        yaw = np.asarray(yaw_rate, dtype=float).tolist()
        lift = np.asarray(cmd.lift, dtype=bool).tolist()
        enable = bool(cmd.enable)
        counter = self._counter
        for i in range(n):
            y = yaw[i]
            y = (ylo if y < ylo else yhi if y > yhi else y) if math.isfinite(y) else 0.0
            c = counter[i] = (counter[i] + 1) & 0xFF
            fast = self._tx_cmd[i]
            if fast is None:
                self._send_msg(fp.Command(self.node_ids[i], y, (wheels[i][0], wheels[i][1]), lift[i], enable, c), now)
                continue
            try:
                data = fast[1](YawRate=y, WheelRate0=wheels[i][0], WheelRate1=wheels[i][1], Enable=enable,
                               Lift=lift[i], Counter=c)
            except fp.ProtocolError as e:
                self.counters["encode_errors"] += 1
                self._event(now, "can_encode_error", f"cannot encode Command: {e}")
                continue
            self._send(fast[0], data, now)
        fid, enc = self._tx_sync
        wall = time.time()  # before the send: every answer to this Sync is stamped later
        if self._send(fid, enc(Tick=tick & 0xFFFF), now):
            self._sync_ring[self._syncs % len(self._sync_ring)] = wall
            self._syncs += 1
        self._tx_mark(now)

    def _write_fd(self, cmd: ActuatorCommand, tick: int, now: float) -> None:
        """Protocol 2: CommandHigh (nodes 9..16, if the build has any), then the SyncCommand (the Sync
        with nodes 1..8): the set-points clamped to the DBC ranges as in protocol 1."""
        n = self.n
        wheels = [[0.0, 0.0] for _ in range(n)]
        wlo, whi = _WHEEL_LIM
        for k, r in enumerate(np.asarray(cmd.wheel_rate, dtype=float).tolist()):
            j, slot = self.wheel_slots[k]
            wheels[j][slot] = (wlo if r < wlo else whi if r > whi else r) if math.isfinite(r) else 0.0
        ylo, yhi = _YAW_LIM
        yaw = np.asarray(cmd.yaw_rate, dtype=float).tolist()
        lift = np.asarray(cmd.lift, dtype=bool).tolist()
        enable = bool(cmd.enable)
        frames = (dict(self._idle_sync), dict(self._idle_high))
        for i in range(n):
            s = self._slot[i]
            if s is None:
                continue
            y = yaw[i]
            y = (ylo if y < ylo else yhi if y > yhi else y) if math.isfinite(y) else 0.0
            named = frames[s[0]]
            names = s[1]
            named[names["YawRate"]] = y
            named[names["WheelRate0"]] = wheels[i][0]
            named[names["WheelRate1"]] = wheels[i][1]
            named[names["Enable"]] = enable
            named[names["Lift"]] = lift[i]
        t16 = tick & 0xFFFF
        if self._tx_high is not None:
            fid, enc = self._tx_high
            try:
                self._send(fid, enc(Counter=t16 & 0xFF, **frames[1]), now)
            except fp.ProtocolError as e:
                self.counters["encode_errors"] += 1
                self._event(now, "can_encode_error", f"cannot encode CommandHigh: {e}")
        fid, enc = self._tx_sync
        try:
            data = enc(Tick=t16, **frames[0])
        except fp.ProtocolError as e:
            self.counters["encode_errors"] += 1
            self._event(now, "can_encode_error", f"cannot encode SyncCommand: {e}")
            data = None
        if data is not None:
            wall = time.time()  # before the send: every answer to this Sync is stamped later
            if self._send(fid, data, now):
                self._sync_ring[self._syncs % len(self._sync_ring)] = wall
                self._syncs += 1
        self._tx_mark(now)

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

    def _drain(self, bus, now: float) -> None:
        """Every frame waiting, until the queue is empty or (after min_rx_per_read frames) the
        wall-time budget is spent. A tick
        is behind when the budget ran out first or the newest frame read was already older than
        the feedback timeout; rx_overload_ticks of them in a row are can_rx_overload."""
        recv = bus.recv
        rx = self._rx
        clock = time.perf_counter
        deadline = clock() + self.rx_budget_s
        self._wall = wall = time.time()
        behind = False
        t_last = None
        floor = self.min_rx_per_read
        fd = self.fd
        for count in range(self.max_rx_per_read):
            try:
                m = recv(timeout=0.0)
            except Exception as e:  # whatever a backend raises: counted, the rest waits for the next tick
                self.counters["decode_errors"] += 1
                self._event(now, "can_rx_error", f"CAN receive failed: {type(e).__name__}: {_one_line(e)}")
                break
            if m is None:
                break
            ts = m.timestamp
            t_last = tf = ts if (ts and ts < wall and self._ts_offset == 0.0) else self._frame_wall(m, wall)
            fast = rx.get(m.arbitration_id)
            if (fast is None or self._logger is not None or m.is_error_frame or m.is_remote_frame
                    or (m.is_fd and not fd) or m.is_extended_id or not self._on_node_frame(m, fast, now, tf)):
                self._on_frame(m, now, tf)
            if count >= floor and clock() > deadline:
                behind = self._falling_behind(wall, t_last)
                break
        else:
            behind = self._falling_behind(wall, t_last)
        if not behind:
            self._budget_lag = None
        if t_last is not None and wall - t_last > self.fb_timeout:
            self.counters["rx_stale_frames"] += 1
            behind = True
        if behind:
            self.counters["rx_overflow"] += 1
            self._rx_behind += 1
            if self._rx_behind == self.rx_overload_ticks:
                self._event(now, "can_rx_overload",
                            f"CAN receive cannot keep up: {self._rx_behind} ticks in a row with frames left after "
                            f"the {self.rx_budget_s * 1e3:.2f} ms budget or older than {self.fb_timeout:g} s",
                            {"ticks": self._rx_behind, "rx_frames": self.counters["rx_frames"]}, force=True)
        else:
            self._rx_behind = 0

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

    def _answered(self, i: int, tf: float) -> None:
        """Node i's Feedback stamped at wall time tf answers the newest Sync sent before tf."""
        s = self._syncs
        a = self._fb_sync[i]
        if a >= s - 1:
            return
        ring = self._sync_ring
        r = len(ring)
        lo = max(a + 1, s - r)
        j = s - 1
        while j >= lo and ring[j % r] > tf:
            j -= 1
        if j >= lo:
            self._fb_sync[i] = j

    def _on_node_frame(self, m, fast, now, tf) -> bool:
        """The hot path for this build's Feedback / WheelFeedback / Heartbeat frames (standard data
        frames): the compiled decoder, no dataclass; the node's state updated in place. Returns False
        (nothing done) when the frame must take the general path (a length mismatch or a range error
        is counted and reported there, exactly as before)."""
        kind, i, length, dec, extra = fast
        data = m.data
        if m.dlc != length or len(data) != length:
            return False
        try:
            v = dec(bytes(data), True)
        except fp.ProtocolError:
            return False
        self.counters["rx_frames"] += 1
        if kind == "Feedback":
            iy, iyr, ip, bits = extra
            self.phi[i] = v[iy]
            self.phi_dot[i] = v[iyr]
            self.pitch[i] = _PITCH_NAME.get(v[ip], "unknown")
            faults = 0
            for ix, bit in bits:
                faults |= v[ix] << bit
            if faults != self.node_faults[i]:
                self.node_faults[i] = fp.Fault(faults)
                self._update_bad(i)
            self.last_fb[i] = now
            newest = self._syncs - 1
            if self._fb_sync[i] < newest:
                ring = self._sync_ring
                if ring[newest % len(ring)] <= tf:  # the usual case: it answers the last Sync
                    self._fb_sync[i] = newest
                else:
                    self._answered(i, tf)
        elif kind == "WheelFeedback":
            ia0, ia1, ir0, ir1, wheels = extra
            for k, slot in wheels:
                self.rho[k] = v[ia1] if slot else v[ia0]
                self.rho_dot[k] = v[ir1] if slot else v[ir0]
        elif kind == "FeedbackFD":
            self._on_feedback_fd(i, v, extra, now, tf)
        else:
            ist, ierr, iver = extra
            code = v[ist]
            st = self._state_names.get(code)
            if st is None:
                st = self._state_names[code] = fp.NodeState(code).name
            if st != self.node_state[i]:
                self._event(now, f"node{self.node_ids[i]}_state", f"node {self.node_ids[i]}: {self.node_state[i]} -> {st}",
                            {"node": self.node_ids[i], "state": st, "error_code": int(v[ierr])}, force=True)
                self.node_state[i] = st
            self.node_error[i] = int(v[ierr])
            ver = int(v[iver])
            if ver != self.node_version[i]:
                self.node_version[i] = ver
            self._update_bad(i)
            self.last_hb[i] = now
        return True

    def _on_feedback_fd(self, i: int, v: list, extra: tuple, now: float, tf: float) -> None:
        """Protocol 2 Feedback (decoded values `v`): joint, faults and wheels of node i."""
        iy, iyr, ip, bits, ia0, ia1, ir0, ir1, wheels = extra
        self.phi[i] = v[iy]
        self.phi_dot[i] = v[iyr]
        self.pitch[i] = _PITCH_NAME.get(v[ip], "unknown")
        faults = 0
        for ix, bit in bits:
            faults |= v[ix] << bit
        if faults != self.node_faults[i]:
            self.node_faults[i] = fp.Fault(faults)
            self._update_bad(i)
        for k, slot in wheels:
            self.rho[k] = v[ia1] if slot else v[ia0]
            self.rho_dot[k] = v[ir1] if slot else v[ir0]
        self.last_fb[i] = now
        self._answered(i, tf)

    def _on_frame(self, m, now, tf=None):
        self.counters["rx_frames"] += 1
        if self._logger is not None:
            if m.channel is None:  # backends that do not name it (virtual): the trace names the bus anyway
                m.channel = self._trace_channel
            try:
                self._logger.on_message_received(m)
            except Exception:
                pass
        if m.is_error_frame:
            self.counters["error_frames"] += 1
            cls = int(m.arbitration_id)
            if cls & CAN_ERR_BUSOFF:
                self.counters["bus_off"] += 1
                if not self._bus_off:
                    self._event(now, "can_bus_off", "CAN controller is bus-off", force=True)
                self._bus_off = True
            elif cls & CAN_ERR_RESTARTED:
                self._event(now, "can_restarted", "CAN controller restarted after bus-off", force=True)
            else:
                self._event(now, "can_error_frame", f"CAN error frame class 0x{cls:03X}",
                            {"error_frames": self.counters["error_frames"]})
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
            kind = getattr(e, "kind", "")
            if kind == "unknown_id":
                self.counters["unknown_frames"] += 1
            elif kind == "length":
                self.counters["short_frames"] += 1
            self._event(now, "can_bad_frame", f"undecodable CAN frame: {e}", {"kind": kind})
            if arb == p.ESTOP_ID and kind == "length":
                self._host_frame(m, fp.EStop(True), now)  # the nodes take any frame on this id as an e-stop
            return
        if isinstance(msg, _HOST_TYPES):
            if not self._host_frame(m, msg, now):
                self.counters["foreign_frames"] += 1
            return
        i = self._node_index.get(getattr(msg, "node", None))
        if isinstance(msg, fp.Feedback) and i is not None:
            self.phi[i] = msg.yaw
            self.phi_dot[i] = msg.yaw_rate
            self.pitch[i] = _PITCH.get(msg.pitch, "unknown")
            self.node_faults[i] = fp.Fault(msg.faults)
            self._update_bad(i)
            self.last_fb[i] = now
            self._answered(i, self._wall if tf is None else tf)
        elif isinstance(msg, fp.FeedbackFD) and i is not None:
            for k, (j, slot) in enumerate(self.wheel_slots):
                if j == i:
                    self.rho[k] = msg.wheel_angle[slot]
                    self.rho_dot[k] = msg.wheel_rate[slot]
            self.phi[i] = msg.yaw
            self.phi_dot[i] = msg.yaw_rate
            self.pitch[i] = _PITCH.get(msg.pitch, "unknown")
            self.node_faults[i] = fp.Fault(msg.faults)
            self._update_bad(i)
            self.last_fb[i] = now
            self._answered(i, self._wall if tf is None else tf)
        elif isinstance(msg, fp.WheelFeedback) and i is not None:
            for k, (j, slot) in enumerate(self.wheel_slots):
                if j == i:
                    self.rho[k] = msg.wheel_angle[slot]
                    self.rho_dot[k] = msg.wheel_rate[slot]
        elif isinstance(msg, fp.Heartbeat) and i is not None:
            st = fp.NodeState(msg.state).name
            if st != self.node_state[i]:
                self._event(now, f"node{self.node_ids[i]}_state", f"node {self.node_ids[i]}: {self.node_state[i]} -> {st}",
                            {"node": self.node_ids[i], "state": st, "error_code": int(msg.error_code)}, force=True)
            self.node_state[i] = st
            self.node_error[i] = int(msg.error_code)
            self.node_version[i] = int(msg.protocol_version)
            self._update_bad(i)
            self.last_hb[i] = now
        else:
            # a node id not in this build
            self.counters["foreign_frames"] += 1
            self._event(now, "can_foreign_frame", f"unexpected frame {type(msg).__name__} on the bus")

    def _host_frame(self, m, msg, now: float) -> bool:
        """A valid host message (Sync / Command / EStop / Reset: a node would act on it). Returns
        True when it is the echo of a frame this link sent; otherwise it is another master's (an
        EStop assertion: another e-stop source), noted for the fault, and False."""
        kind = type(msg).__name__
        if self._echo:
            key = (m.arbitration_id, bytes(m.data))
            try:
                self._sent.remove(key)
            except ValueError:
                pass
            else:
                self.counters["own_echo_frames"] += 1
                return True
        self.counters["foreign_master_frames"] += 1
        if kind == "EStop" and msg.active:
            first = now - self._foreign_estop_t > self.foreign_hold
            self._foreign_estop_t = now
            name, what = "can_foreign_estop", "an EStop assertion"
        else:
            first = now - self._foreign_master_t > self.foreign_hold
            self._foreign_master_t = now
            name, what = "can_foreign_master", f"a {kind} frame (0x{m.arbitration_id:03X})"
        if first or self._due(now, name):
            self._event(now, name, f"another master on the CAN bus: {what} this daemon did not send",
                        {"kind": kind, "arbitration_id": int(m.arbitration_id),
                         "foreign_master_frames": self.counters["foreign_master_frames"]}, force=first)
        return False

    def _update_bad(self, i) -> None:
        v = self.node_version[i]
        self._node_bad[i] = bool(self.node_state[i] in ("FAULT", "ESTOP") or (v is not None and v != self.proto.PROTOCOL_VERSION)
                                 or self.node_faults[i] & fp.LATCHED_FAULTS)

    def _faults(self, now) -> list[str]:
        newest = self._syncs - 1  # index of the last Sync sent
        k = self.fb_syncs
        tx_rate_bad = self.counters["tx_errors"] > 0 and self._tx_rate_bad(now)
        if (self._bus is not None and not self._bus_off and self._tx_consecutive < self.tx_limit and not tx_rate_bad
                and self._rx_behind < self.rx_overload_ticks and now - self._foreign_master_t > self.foreign_hold
                and now - self._foreign_estop_t > self.foreign_hold
                and not any(self._node_bad) and now - min(self.last_hb.tolist()) <= self.hb_timeout
                and newest - min(self._fb_sync) <= k):
            return []  # the common case: nothing to name (the loop below would find nothing)
        out = []
        if self._bus is None:
            out.append("can_closed")
        if self._bus_off:
            out.append("can_bus_off")
        if self._tx_consecutive >= self.tx_limit:
            out.append("can_tx")
        if tx_rate_bad:
            out.append("can_tx_rate")
        if self._rx_behind >= self.rx_overload_ticks:
            out.append("can_rx_overload")
        if now - self._foreign_master_t <= self.foreign_hold:
            out.append("can_foreign_master")
        if now - self._foreign_estop_t <= self.foreign_hold:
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
                out.append(f"node{nid}_faults:{_fault_names(lf)}")
        return out


def _fault_names(f) -> str:
    return "|".join(m.name.lower() for m in fp.Fault if m.value and (f & m) == m)


def _channel_name(bus, configured) -> str:
    """The channel a trace names for this bus: the backend's own name (socketcan `channel`, virtual
    `channel_id`), else the configured one (python-can's writers would write `vcan0` for every bus)."""
    for attr in ("channel_id", "channel"):
        v = getattr(bus, attr, None)
        if isinstance(v, (str, int)) and not isinstance(v, bool) and str(v):
            return str(v)
    return str(configured)


def _open_trace(path: str):
    """can.Logger for `path`, or CanSetupError naming the file, the reason and the formats."""
    from pathlib import Path

    formats = ", ".join(TRACE_SUFFIXES)
    suffix = Path(path).suffix.lower()
    if suffix not in TRACE_SUFFIXES:
        raise CanSetupError(f"CAN trace {path!r}", f"unknown trace format {suffix or '(no extension)'!r}: set "
                            f"--can-trace / can.trace to a file name ending in one of {formats}")
    try:
        return can.Logger(path)
    except OSError as e:
        why = e.strerror or _one_line(e)
        raise CanSetupError(f"CAN trace {path!r}", f"cannot create the file ({why}): set --can-trace / can.trace to "
                            f"a writable path ending in one of {formats}") from None
    except Exception as e:
        raise CanSetupError(f"CAN trace {path!r}", f"cannot open the trace ({type(e).__name__}: {_one_line(e)}): set "
                            f"--can-trace / can.trace to a writable path ending in one of {formats}") from None
