"""`amr-hil commission`: the commissioning procedure of amrctl against the simulated robot, in lock-step
(`commission`), and the simulated robot in real time for `amrctl commission` itself (`RealtimeRobot`).

The plant and the virtual nodes are built with a miswiring (`hil.world.miswire`); the commissioning master is on the
other end of a python-can virtual bus (in-process, nothing leaves the machine); each master period the nodes
handle the frames at the master's time (`VirtualNodes.pump`), the plant advancing at every Sync. The pose
stream is the plant's head pose (the mocap without noise).
"""
from __future__ import annotations

import math

import can

from amrd.commission import analysis
from amrd.commission.master import Master
from amrd.commission.procedure import MotionLimits, Procedure

from hil.world.miswire import Miswire
from hil.world.nodes import VirtualNodes
from hil.world.plant import Plant, PlantParams
from hil.world.plant_params import PRESETS
from hil.run.rig import open_buses
from amrd import payloads


def plant_for(miswire: Miswire, preset: str = "xm430") -> PlantParams:
    """The plant of preset `preset` (hil.world.plant_params.PRESETS) with this miswiring's changes."""
    return PRESETS[preset](**miswire.plant_changes())


def commission(build, miswire: Miswire, pose: bool = True, limits: MotionLimits | None = None,
               preset: str = "xm430") -> dict:
    """Run the procedure on the plant `preset`; -> the analysis (findings, table, calibration) plus the raw
    `result`."""
    plant = Plant(build, plant_for(miswire, preset), w0=(0.0, 0.0, math.pi))
    bus_m, bus_n = open_buses("virtual", fd=bool(build.can.fd), buses=build.can.buses)  # FD, several buses
    try:
        nodes = VirtualNodes(build, plant, bus_n, miswire=miswire, sync_timeout=None)
        nodes.record_applied = False
        nodes.step_plant_on_sync()
        clock = [0.0]

        def wait(dt):
            clock[0] += dt
            nodes.pump(clock[0])

        m = Master(bus_m, build.rate_hz, wait, fd=bool(build.can.fd))
        res = Procedure(build, m, pose=(lambda: plant.w()) if pose else None, limits=limits).run()
        out = analysis.analyse(build, res)
        out["result"] = res.to_dict()
        out["miswire"] = miswire.spec
        out["plant"] = preset
        out["final"] = {"node_states": [s.name for s in nodes.states()],
                        "lifted": [bool(x) for x in plant.lift_req], "phi": [float(x) for x in plant.phi()]}
        return out
    finally:
        bus_m.shutdown()
        bus_n.shutdown()


class RealtimeRobot:
    """The miswired simulated robot in real time, for `amrctl commission` on a real clock: the virtual nodes and
    the plant in a thread on python-can's virtual bus `channel` (the plant advancing one period at each Sync),
    and with `pose_endpoint` (tcp/127.0.0.1:PORT) a zenoh peer listening there that
    publishes the head pose on amr/<robot>/pose at `pose_hz`. Every loop is bounded by `max_s`; use as a context
    manager (the threads stop and the bus and session close on exit)."""

    def __init__(self, build, miswire: Miswire, channel: str, pose_endpoint: str | None = None,
                 robot: str = "amr1", pose_hz: float = 100.0, max_s: float = 120.0, preset: str = "xm430"):
        import threading

        self.build, self.mis, self.channel = build, miswire, channel
        self.pose_endpoint, self.robot, self.pose_hz, self.max_s = pose_endpoint, robot, pose_hz, max_s
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.plant = Plant(build, plant_for(miswire, preset), w0=(0.0, 0.0, math.pi))
        self.bus = self.session = None
        self.threads: list = []
        self.syncs = 0
        self.poses = 0

    def __enter__(self) -> "RealtimeRobot":
        import threading

        try:
            self.bus = can.Bus(interface="virtual", channel=self.channel)
            self.nodes = VirtualNodes(self.build, self.plant, self.bus, miswire=self.mis, sync_timeout=0.5)
            self.nodes.record_applied = False
            self.nodes.on_sync(self._step)
            if self.pose_endpoint is not None:
                import zenoh

                from amrd.io.zenoh.config import make_config

                self.session = zenoh.open(make_config(mode="peer", listen=[self.pose_endpoint]))
            self.threads = [threading.Thread(target=self._nodes_main, daemon=True, name="rt-robot-nodes")]
            if self.session is not None:
                self.threads.append(threading.Thread(target=self._pose_main, daemon=True, name="rt-robot-pose"))
            for t in self.threads:
                t.start()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=2.0)
        if self.session is not None:
            self.session.close()
            self.session = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def _step(self, now: float) -> None:
        """One period of physics per Sync: the master's deadlines are the robot's time (a starved nodes thread
        on a loaded host must not make the servos look faster or slower than they are)."""
        with self.lock:
            self.plant.step(1.0 / self.build.rate_hz)

    def _nodes_main(self) -> None:
        import time

        end = time.monotonic() + self.max_s
        while not self.stop.is_set() and time.monotonic() < end:
            if self.nodes.wait_sync(time.monotonic, timeout=0.05):
                self.syncs += 1
                self.nodes.pump(time.monotonic(), now_fn=time.monotonic)

    def _pose_main(self) -> None:
        import time


        pub = self.session.declare_publisher(payloads.keys(self.robot)["pose"])
        period = 1.0 / self.pose_hz
        end = time.monotonic() + self.max_s
        nxt = time.monotonic()
        while not self.stop.is_set() and time.monotonic() < end:
            with self.lock:
                w = self.plant.w()
            self.poses += 1
            pub.put(payloads.pose_payload(w, self.poses, time.time()))
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
        pub.undeclare()

    def final(self) -> dict:
        """Node states, lifted axes and joint angles (to check that everything was left disabled and grounded)."""
        with self.lock:
            return {"node_states": [s.name for s in self.nodes.states()],
                    "lifted": [bool(x) for x in self.plant.lift_req], "phi": [float(x) for x in self.plant.phi()]}
