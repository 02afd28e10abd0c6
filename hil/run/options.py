"""What a HIL run is asked to do (`RunOptions`) and the build it runs the daemon with (`prepared_build`)."""
from __future__ import annotations

from dataclasses import dataclass, field

from amrd.build.config import Build

from hil.run.scenario import Scenario


@dataclass
class RunOptions:
    bus: str = "virtual"  # "virtual" | "socketcan:CHANNEL"
    clock: str = "lockstep"  # "lockstep" | "realtime"
    nodes: str = "thread"  # real time: "thread" (nodes + plant in this process) | "process" (their own)
    child_priority: int = 0  # --nodes process: SCHED_FIFO priority of the nodes' and mocap's processes (0: default)
    # --nodes process: the CPUs the nodes' and mocap's processes run on (empty: anywhere), e.g. the core the daemon's
    # loop is not pinned to, as the robot's nodes run on processors of their own
    child_cpus: tuple = ()
    duration: float | None = None
    seed: int | None = None
    controller: str | None = None
    report_dir: str | None = None
    progress: bool | None = None  # None: only when stderr is a terminal
    soak: bool = False  # loop the obstacle pass (repeat every scenario duration)
    preroll_s: float = 0.3
    ack_timeout_s: float = 2.0
    cyclictest: bool = True
    keep_series: bool = True
    # lock-step: the run ends after the first tick that leaves the daemon out of RUNNING (a guard's stop or a
    # fault: nothing restarts it in lock-step, so the rest would be the stopped robot); False: the whole duration
    end_on_stop: bool = False
    max_record: int = 200_000
    rss_every_s: float = 5.0
    warmup_s: float = 120.0  # soak: the memory growth is judged from the first sample this long after the start
    trace_memory: str = ""  # soak: tracemalloc (hil.results.memtrace) in "all" / "daemon" / "nodes" processes, slow
    build_changes: dict = field(default_factory=dict)
    serve: bool = False  # --serve: wait for an operator (hil/run/serve.py); real time only
    listen: str | None = None  # the daemon's zenoh endpoint (tcp/127.0.0.1:PORT); None: a free port
    # the daemon's zenoh session also connects to these routers (hil.studies.fleet); its local link (the mocap's
    # session) stays the direct tcp/127.0.0.1 connection. Credentials for a router with access control.
    zenoh_connect: tuple = ()
    zenoh_user: str | None = None
    zenoh_password: str | None = None
    zenoh_reconnect_s: float = 0.5
    # "peer": the daemon listens for the mocap's direct link; "client": the daemon is a client of the routers
    # only and the mocap reaches it through them (a router loss is then a pose loss)
    zenoh_mode: str = "peer"
    # the robot wired differently from its build file (hil.world.miswire.Miswire: swapped ids, reversed encoder, ...);
    # None: wired as the build says
    miswire: object = None
    # the daemon's CAN trace (python-can's format by suffix; .log: candump, what `python -m cantools decode` reads)
    can_trace: str | None = None
    # real time: a StartGate held by whoever starts several runs together (hil.studies.fleet); None: start when ready
    start_gate: object = None


def traced(trace_memory, process: str) -> bool:
    """Whether --trace-memory (`trace_memory`: "", "all", "daemon" or "nodes"; True: all) traces `process`."""
    if trace_memory is True:
        return True
    return bool(trace_memory) and trace_memory in ("all", process)


class HilError(RuntimeError):
    pass


class StartGate:
    """Several real-time runs start together, in two steps. `opened`: the run's rig is open (plant and its
    compiled kernels, virtual nodes, daemon with its selection worker, zenoh sessions), nothing of it runs yet;
    it waits (bounded) for `loops`: the fleet opens it when every robot's rig is open, so that no daemon sends
    Syncs to its nodes while another robot of the host still loads its code and opens its rig. `ready`: the
    daemon has poses and feedback; it waits (bounded) for `go`: the fleet opens it when every robot is ready,
    so that the motions begin at one moment."""

    WAIT_S = 60.0

    def __init__(self):
        import threading

        self.opened = threading.Event()
        self.loops = threading.Event()
        self.ready = threading.Event()
        self.go = threading.Event()

    def wait_loops(self) -> None:
        self.opened.set()
        if not self.loops.wait(self.WAIT_S):
            raise HilError(f"the fleet did not start this robot's loops within {self.WAIT_S:g} s of its rig being open")

    def wait(self) -> None:
        self.ready.set()
        if not self.go.wait(self.WAIT_S):
            raise HilError(f"the fleet did not start this robot within {self.WAIT_S:g} s of it being ready")


def parse_bus(spec: str) -> tuple[str, str | None]:
    """--bus: 'virtual' -> ("virtual", None); 'socketcan:CHANNEL' -> ("socketcan", CHANNEL)."""
    if spec == "virtual":
        return "virtual", None
    if spec.startswith("socketcan:") and len(spec) > len("socketcan:"):
        return "socketcan", spec.split(":", 1)[1]
    raise HilError(f"--bus: got {spec!r}, expected 'virtual' or 'socketcan:CHANNEL' (e.g. socketcan:vcan0)")


def prepared_build(sc: Scenario, opts: RunOptions) -> Build:
    """The scenario's build with the HIL's configuration: controller, telemetry every tick in lock-step (the
    recording is made from it, tick by tick; in real time the daemon keeps the build's zenoh.telemetry_hz, as on
    the robot: the recorder takes the latest document, and with --nodes thread the daemon's documents at every
    tick shared the interpreter lock with the nodes thread), inline selection in lock-step (determinism), CAN
    interface/channel from --bus, then opts.build_changes."""
    b = sc.build
    changes: dict = {"control": {"controller": opts.controller or sc.controller}}
    if opts.clock == "lockstep":
        changes["zenoh"] = {"telemetry_hz": b.rate_hz}
        changes["realtime"] = {"selection_worker": "inline"}
    iface, chan = parse_bus(opts.bus)
    changes["can"] = {"interface": iface, "channel": chan or b.can.channel}
    for k, v in opts.build_changes.items():
        changes[k] = {**changes.get(k, {}), **v} if isinstance(v, dict) else v
    out = b.with_changes(**changes)
    buses = out.can.buses
    if buses and iface == "socketcan":  # several buses: --bus socketcan:CH0,CH1,... names them in order
        chans = chan.split(",")
        if len(chans) != len(buses):
            raise HilError(f"--bus: this build has {len(buses)} CAN buses (can.buses): name one channel each, "
                           f"e.g. socketcan:{','.join(f'vcan{i}' for i in range(len(buses)))}")
        out = out.with_changes(can={"buses": [{"channel": c, "nodes": list(x["nodes"])} for c, x in zip(chans, buses)]})
    return out
