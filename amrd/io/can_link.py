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
        m = can.Message(arbitration_id=arb, data=data, is_extended_id=False)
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
        wheels = [[0.0, 0.0] for _ in range(self.n)]
        for k, (j, slot) in enumerate(self.wheel_slots):
            r = float(cmd.wheel_rate[k])
            wheels[j][slot] = min(max(r, _WHEEL_LIM[0]), _WHEEL_LIM[1]) if math.isfinite(r) else 0.0
        for i in range(self.n):
            y = float(cmd.yaw_rate[i])
            y = min(max(y, _YAW_LIM[0]), _YAW_LIM[1]) if math.isfinite(y) else 0.0
            self._counter[i] = (self._counter[i] + 1) & 0xFF
            msg = fp.Command(self.node_ids[i], y, (wheels[i][0], wheels[i][1]), bool(cmd.lift[i]),
                             bool(cmd.enable), self._counter[i])
            self._send_msg(msg, now)
        self._send_msg(fp.Sync(tick & 0xFFFF), now)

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
            for _ in range(self.max_rx_per_read):
                try:
                    m = bus.recv(timeout=0.0)
                except (can.CanError, OSError, ValueError) as e:
                    self.counters["decode_errors"] += 1
                    self._event(now, "can_rx_error", f"CAN receive failed: {type(e).__name__}: {e}")
                    break
                if m is None:
                    break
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
            self.last_hb[i] = now
        else:
            # host messages from another sender, or a node id not in this build
            self.counters["foreign_frames"] += 1
            self._event(now, "can_foreign_frame", f"unexpected frame {type(msg).__name__} on the bus")

    def _faults(self, now) -> list[str]:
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
