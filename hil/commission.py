"""`amr-hil commission`: the commissioning procedure of amrctl against the simulated robot, in lock-step.

The plant and the virtual nodes are built with a miswiring (`hil.miswire`); the commissioning master is on the
other end of a python-can virtual bus (in-process, nothing leaves the machine); each master period the nodes
handle the frames at the master's time (`VirtualNodes.pump`), the plant advancing at every Sync. The pose
stream is the plant's head pose (the mocap without noise).
"""
from __future__ import annotations

import math
import uuid

import can

from amrd.commission import analysis
from amrd.commission.master import Master
from amrd.commission.procedure import MotionLimits, Procedure

from .miswire import Miswire
from .nodes import VirtualNodes
from .plant import Plant, PlantParams


def commission(build, miswire: Miswire, pose: bool = True, limits: MotionLimits | None = None) -> dict:
    """Run the procedure; -> the analysis (findings, table, calibration) plus the raw `result`."""
    plant = Plant(build, PlantParams(**miswire.plant_changes()), w0=(0.0, 0.0, math.pi))
    ch = f"amr-commission-{uuid.uuid4().hex[:12]}"
    bus_m, bus_n = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    try:
        nodes = VirtualNodes(build, plant, bus_n, miswire=miswire, sync_timeout=None)
        nodes.record_applied = False
        nodes.step_plant_on_sync()
        clock = [0.0]

        def wait(dt):
            clock[0] += dt
            nodes.pump(clock[0])

        m = Master(bus_m, build.rate_hz, wait)
        res = Procedure(build, m, pose=(lambda: plant.w()) if pose else None, limits=limits).run()
        out = analysis.analyse(build, res)
        out["result"] = res.to_dict()
        out["miswire"] = miswire.spec
        out["final"] = {"node_states": [s.name for s in nodes.states()],
                        "lifted": [bool(x) for x in plant.lift_req], "phi": [float(x) for x in plant.phi()]}
        return out
    finally:
        bus_m.shutdown()
        bus_n.shutdown()
