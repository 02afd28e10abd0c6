"""CAN link: python-can bus + firmware_protocol codec, implementing the runtime's `BusPort`.

The bus is chosen only by configuration (build section `can`: `interface`, `channel`; e.g.
socketcan/can0 on the robot, virtual/<any> in tests) or passed in already open.

Per tick `write()` sends one Command per node (axis order), then one Sync. `read()` drains the
receive queue without blocking and decodes Feedback / WheelFeedback / Heartbeat. Nothing here
raises into the loop: error frames, bus-off, failed sends (ENOBUFS -> OSError / can.CanError),
unknown or short frames, node faults and missing heartbeats/feedback become counters, events
and fault names (`BusReading.faults`).

Wheel mapping: wheel k of the build (0-based, on axis j_k) is wheel slot 0 or 1 of the node of
axis j_k, in order of appearance in geometry.active_wheels.

Optional trace: `can.trace` = a file name; python-can's `can.Logger` picks the format from the
suffix (.blf, .asc, .log = candump, .csv, ...); every sent and received frame is logged.
"""
from __future__ import annotations

import math
import time

import numpy as np

import can
import firmware_protocol as fp

from ..runtime.ports import ActuatorCommand, BusReading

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


def open_bus(section: dict, interface: str | None = None, channel: str | None = None) -> can.BusABC:
    """A python-can bus from the build's `can` section (overrides from the command line)."""
    iface = interface or section["interface"]
    chan = channel or section["channel"]
    if iface == "udp_multicast":
        raise ValueError("can.interface: udp_multicast is not allowed (it leaves the machine); use virtual or socketcan")
    kw = {}
    if iface not in ("socketcan", "virtual"):
        kw["bitrate"] = section["bitrate"]  # socketcan: the bitrate is set by networkd / ip link
    return can.Bus(interface=iface, channel=chan, **kw)


class CanLink:
    """BusPort on a python-can bus. `bus`: an open BusABC (not shut down by close()) or None to
    open one from the build's `can` section."""

    def __init__(self, build, bus: can.BusABC | None = None, trace: str | None = None,
                 interface: str | None = None, channel: str | None = None):
        sec = build.section("can")
        saf = build.section("safety")
        self.build = build
        self.n = build.n
        self.node_ids = list(sec["node_ids"] or range(1, build.n + 1))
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
        self._trace_path = trace if trace is not None else sec["trace"]
        self._logger = None
        self.hb_timeout = saf["heartbeat_timeout_s"]
        self.fb_timeout = saf["feedback_timeout_s"]
        self.tx_limit = saf["can_tx_error_limit"]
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
        self._events: list = []
        self._last_event: dict = {}
        self.counters = {
            "tx_frames": 0, "rx_frames": 0, "tx_errors": 0, "error_frames": 0, "bus_off": 0,
            "decode_errors": 0, "unknown_frames": 0, "short_frames": 0, "encode_errors": 0,
            "foreign_frames": 0, "rx_overflow": 0,
        }
        self.max_rx_per_read = 64 + 8 * n
        self._build_fast_tables()

    def _build_fast_tables(self) -> None:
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
        self._state_names: dict = {}
        self._node_bad = [False] * self.n  # node state FAULT/ESTOP, protocol version or latched faults

    # ------------------------------------------------------------ lifecycle
    def open(self, now: float) -> None:
        if self._bus is None:
            self._bus = open_bus(self.build.section("can"), self._iface, self._chan)
        if self._trace_path:
            try:
                self._logger = can.Logger(self._trace_path)
            except Exception as e:  # an unusable trace path is reported, not fatal
                self._event(now, "can_trace", f"CAN trace {self._trace_path!r} not opened: {e}", force=True)
                self._logger = None
        self._t_open = now
        self.last_fb[:] = now
        self.last_hb[:] = now

    def close(self) -> None:
        if self._logger is not None:
            try:
                self._logger.stop()
            except Exception:
                pass
            self._logger = None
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

    def _send(self, arb: int, data: bytes, now: float) -> bool:
        m = can.Message(arbitration_id=arb, is_extended_id=False, dlc=len(data))
        m.data = data  # the immutable payload as is (no bytearray copy; a receiver's deepcopy shares it)
        try:
            self._bus.send(m, timeout=0.0)
        except (can.CanError, OSError, ValueError) as e:
            self.counters["tx_errors"] += 1
            self._tx_consecutive += 1
            self._event(now, "can_tx_error", f"CAN send failed: {type(e).__name__}: {e}",
                        {"tx_errors": self.counters["tx_errors"]})
            return False
        self._tx_consecutive = 0
        self.counters["tx_frames"] += 1
        if self._logger is not None:
            m.timestamp = time.time()
            try:
                self._logger.on_message_received(m)
            except Exception:
                pass
        return True

    def _send_msg(self, msg, now) -> bool:
        try:
            arb, data = fp.encode(msg)
        except fp.ProtocolError as e:
            self.counters["encode_errors"] += 1
            self._event(now, "can_encode_error", f"cannot encode {type(msg).__name__}: {e}")
            return False
        return self._send(arb, data, now)

    # ------------------------------------------------------------ BusPort
    def write(self, cmd: ActuatorCommand, tick: int, now: float) -> None:
        if self._bus is None:
            return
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
        self._send(fid, enc(Tick=tick & 0xFFFF), now)

    def estop(self, now: float = 0.0) -> None:
        if self._bus is not None:
            self._send_msg(fp.EStop(True), now)

    def release_estop(self, now: float = 0.0) -> None:
        if self._bus is not None:
            self._send_msg(fp.EStop(False), now)

    def reset(self, now: float = 0.0) -> None:
        if self._bus is not None:
            self._send_msg(fp.EStop(False), now)
            self._send_msg(fp.Reset(0, fp.ResetAction.CLEAR_FAULTS), now)
        self._bus_off = False

    def read(self, now: float) -> BusReading:
        bus = self._bus
        if bus is not None:
            recv = bus.recv
            rx = self._rx
            for _ in range(self.max_rx_per_read):
                try:
                    m = recv(timeout=0.0)
                except (can.CanError, OSError, ValueError) as e:
                    self.counters["decode_errors"] += 1
                    self._event(now, "can_rx_error", f"CAN receive failed: {type(e).__name__}: {e}")
                    break
                if m is None:
                    break
                fast = rx.get(m.arbitration_id)
                if (fast is None or self._logger is not None or m.is_error_frame or m.is_remote_frame or m.is_fd
                        or m.is_extended_id or not self._on_node_frame(m, fast, now)):
                    self._on_frame(m, now)
            else:
                self.counters["rx_overflow"] += 1
        faults = self._faults(now)
        events, self._events = self._events, []
        return BusReading(
            phi=self.phi.copy(), phi_dot=self.phi_dot.copy(), rho=self.rho.copy(), rho_dot=self.rho_dot.copy(),
            pitch=list(self.pitch), feedback_age=now - self.last_fb, node_state=list(self.node_state),
            faults=faults, events=events, counters=dict(self.counters),
        )

    def _on_node_frame(self, m, fast, now) -> bool:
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
        elif kind == "WheelFeedback":
            ia0, ia1, ir0, ir1, wheels = extra
            for k, slot in wheels:
                self.rho[k] = v[ia1] if slot else v[ia0]
                self.rho_dot[k] = v[ir1] if slot else v[ir0]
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

    def _on_frame(self, m, now):
        self.counters["rx_frames"] += 1
        if self._logger is not None:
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
        try:
            msg = fp.from_can_message(m)
        except fp.ProtocolError as e:
            self.counters["decode_errors"] += 1
            kind = getattr(e, "kind", "")
            if kind == "unknown_id":
                self.counters["unknown_frames"] += 1
            elif kind == "length":
                self.counters["short_frames"] += 1
            self._event(now, "can_bad_frame", f"undecodable CAN frame: {e}", {"kind": kind})
            return
        i = self._node_index.get(getattr(msg, "node", None))
        if isinstance(msg, fp.Feedback) and i is not None:
            self.phi[i] = msg.yaw
            self.phi_dot[i] = msg.yaw_rate
            self.pitch[i] = _PITCH.get(msg.pitch, "unknown")
            self.node_faults[i] = fp.Fault(msg.faults)
            self._update_bad(i)
            self.last_fb[i] = now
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
            # host messages from another sender, or a node id not in this build
            self.counters["foreign_frames"] += 1
            self._event(now, "can_foreign_frame", f"unexpected frame {type(msg).__name__} on the bus")

    def _update_bad(self, i) -> None:
        v = self.node_version[i]
        self._node_bad[i] = bool(self.node_state[i] in ("FAULT", "ESTOP") or (v is not None and v != fp.PROTOCOL_VERSION)
                                 or self.node_faults[i] & fp.LATCHED_FAULTS)

    def _faults(self, now) -> list[str]:
        if (self._bus is not None and not self._bus_off and self._tx_consecutive < self.tx_limit
                and not any(self._node_bad) and now - min(self.last_hb.tolist()) <= self.hb_timeout
                and now - min(self.last_fb.tolist()) <= self.fb_timeout):
            return []  # the common case: nothing to name (the loop below would find nothing)
        out = []
        if self._bus is None:
            out.append("can_closed")
        if self._bus_off:
            out.append("can_bus_off")
        if self._tx_consecutive >= self.tx_limit:
            out.append("can_tx")
        for i, nid in enumerate(self.node_ids):
            if now - self.last_hb[i] > self.hb_timeout:
                out.append(f"node{nid}_heartbeat")
            if now - self.last_fb[i] > self.fb_timeout:
                out.append(f"node{nid}_feedback")
            st = self.node_state[i]
            if st in ("FAULT", "ESTOP"):
                out.append(f"node{nid}_{st.lower()}")
            v = self.node_version[i]
            if v is not None and v != fp.PROTOCOL_VERSION:
                out.append(f"node{nid}_protocol_version")
            lf = self.node_faults[i] & fp.LATCHED_FAULTS
            if lf:
                out.append(f"node{nid}_faults:{_fault_names(lf)}")
        return out


def _fault_names(f) -> str:
    return "|".join(m.name.lower() for m in fp.Fault if m.value and (f & m) == m)
