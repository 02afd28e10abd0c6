"""Fault injection, timed on the scenario clock (tau = seconds since the start command).

Each fault kind, what is injected, and the daemon's expected response (asserted in tests/hil/test_hil_faults.py):

  pose_dropout   no mocap samples for duration_s     > safety.pose_timeout_s: controlled stop (STOPPED, guard
                                                       pose_stale), joint rates zero, wheels grounded.
                                                       shorter: keeps RUNNING.
  pose_delay     extra latency delay_s for duration_s keeps RUNNING (delay < pose_timeout_s); head error bounded.
  can_loss       frames lost with probability p        p < 1: keeps RUNNING, the nodes count command gaps,
                 (rx = host->node Command/Reset,        no latched fault.  p = 1 on rx (no command arrives):
                 tx = everything node->host; SYNC and   after can.command_timeout_ticks SYNCs every node stops
                 EStop are never dropped)               (FAULT, COMMAND_TIMEOUT); the daemon goes FAULT.
  silent_node    one node dies (no rx, no tx, motors   FAULT naming that node (nodeK_feedback / _heartbeat)
                 off)                                   within feedback_timeout_s + a few ticks; all stopped.
  bus_errors     `count` CAN error frames on the bus   counted (can error_frames), events, keeps RUNNING.
                 (bus_off: a bus-off error frame)       bus_off: FAULT can_bus_off.
  estop          source=command: the daemon's estop    ESTOP within one tick: EStop frame on the bus, every
                 command; source=bus: an EStop frame     node in ESTOP, the plant stops. source=bus: the nodes
                 from a bus e-stop button               latch ESTOP; the daemon goes FAULT (nodes in ESTOP).
  obstacle_jump  the obstacle teleports by dp (or only  keeps RUNNING, rates within the build's limits, no
                 its measurement: measured_only)        collision.
"""
from __future__ import annotations

import can
import firmware_protocol as fp
import numpy as np

from hil.run.scenario import Fault

EXPECTED = {
    "pose_dropout": "STOPPED (guard pose_stale) if duration_s > safety.pose_timeout_s, else RUNNING",
    "pose_delay": "RUNNING, head error bounded",
    "can_loss": "RUNNING with command gaps counted (p < 1); FAULT via the nodes' command timeout (p = 1, rx)",
    "silent_node": "FAULT naming the node (feedback/heartbeat timeout)",
    "bus_errors": "RUNNING with error frames counted; FAULT can_bus_off for a bus-off",
    "estop": "ESTOP within one tick, nodes in ESTOP (command); FAULT with nodes in ESTOP (bus)",
    "obstacle_jump": "RUNNING, rates within limits, no collision",
}

CAN_ERR_PROT = 0x008
CAN_ERR_BUSERROR = 0x080
CAN_ERR_BUSOFF = 0x040


class FaultInjector:
    """Applies the scenario's faults to the plant, the nodes and the mocap as tau passes their times.

    `command(verb, payload)` sends a daemon command (the runner's path to the daemon). `log` records
    (tau, kind, what) for the report."""

    def __init__(self, faults: list[Fault], plant, nodes, mocap, command):
        self.faults = sorted(faults, key=lambda f: f.at_s)
        self.plant = plant
        self.nodes = nodes
        self.mocap = mocap
        self.command = command
        self._started = [False] * len(self.faults)
        self._ended = [False] * len(self.faults)
        self._saved = {}
        self.log: list[tuple[float, str, str]] = []

    def update(self, tau: float, now: float) -> None:
        for i, f in enumerate(self.faults):
            if not self._started[i] and tau >= f.at_s - 1e-9:
                self._started[i] = True
                self._start(i, f, now)
                self.log.append((tau, f.type, "start"))
            if self._started[i] and not self._ended[i] and f.duration_s > 0 and tau >= f.at_s + f.duration_s - 1e-9:
                self._ended[i] = True
                self._end(i, f)
                self.log.append((tau, f.type, "end"))

    def _start(self, i: int, f: Fault, now: float) -> None:
        n = self.nodes
        if f.type == "pose_dropout":
            self.mocap.schedule_dropout(now, now + f.duration_s)
        elif f.type == "pose_delay":
            self.mocap.schedule_delay(now, now + f.duration_s, f.delay_s)
        elif f.type == "can_loss":
            self._saved[i] = (n.rx_loss, n.tx_loss)
            if f.direction in ("rx", "both"):
                n.rx_loss = f.p
            if f.direction in ("tx", "both"):
                n.tx_loss = f.p
        elif f.type == "silent_node":
            n.silent.add(f.node - 1)
            n.apply()
        elif f.type == "bus_errors":
            cls = CAN_ERR_BUSOFF if f.bus_off else (CAN_ERR_PROT | CAN_ERR_BUSERROR)
            n.inject_error_frames(f.count, cls)
        elif f.type == "estop":
            if f.source == "command":
                self.command("estop", b"")
            else:
                msg = fp.to_can_message(fp.EStop(True))
                n.bus.send(msg)  # to the daemon (and anything else on the bus)
                n.handle(can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False), now)
        elif f.type == "obstacle_jump":
            ids = [o.id for o in self.plant.obstacle_specs]
            idx = ids.index(f.obstacle) if f.obstacle else 0
            if f.measured_only:
                self.mocap.obstacle_offsets[idx] = self.mocap.obstacle_offsets.get(idx, 0.0) + np.asarray(f.dp, dtype=float)
            else:
                self.plant.jump_obstacle(idx, f.dp)

    def _end(self, i: int, f: Fault) -> None:
        if f.type == "can_loss":
            self.nodes.rx_loss, self.nodes.tx_loss = self._saved.pop(i, (0.0, 0.0))
        elif f.type == "obstacle_jump" and f.measured_only:
            ids = [o.id for o in self.plant.obstacle_specs]
            self.mocap.obstacle_offsets.pop(ids.index(f.obstacle) if f.obstacle else 0, None)
