"""The HIL runner: the unchanged daemon drives the pymunk plant through the CAN protocol, fed by the mocap
emulator over zenoh (loopback only). `HilRun(scenario, RunOptions(...)).run()` -> the metrics dict.

The parts, one concern each:
  options.py       RunOptions, the prepared build (controller, telemetry, selection worker, CAN channel)
  rig.py           the wiring: plant, virtual nodes, daemon, zenoh session, mocap, faults
  run_lockstep.py  lock-step on a SteppedClock (deterministic, faster than real time)
  run_realtime.py  the daemon's own loop on the monotonic clock, beside cyclictest
  run_xproc.py     the same with the nodes + plant and the mocap in processes of their own (--nodes process)
  recording.py     the per-tick series (telemetry beside the plant's truth) or running extrema
  soak.py          memory samples and the replayed recovery after a trip
  metrics.py       the metrics document (DETERMINISTIC_KEYS: identical between two lock-step runs)
"""
from __future__ import annotations

import math
import sys
import time

from hil.results.metrics import DETERMINISTIC_KEYS, run_metrics
from hil.run.options import traced
from hil.run.options import HilError, RunOptions, parse_bus, prepared_build
from hil.run.recording import REALTIME_EVERY_S, Recorder
from hil.run.rig import Rig, open_buses
from hil.run.lockstep import Lockstep
from hil.run.realtime import Realtime
from hil.run.xproc import CrossProcess, RemoteRecorder, XprocRig
from hil.run.scenario import Scenario, load_scenario
from hil.run.serve import Serve
from hil.results.soak import Soak

# build changes of the grounded baseline: a mode table of the all-grounded mode alone (no axis ever lifts)
GROUNDED_BASELINE = {"modes": {"table": "reduced", "reduced": [[]]}}

__all__ = ["DETERMINISTIC_KEYS", "GROUNDED_BASELINE", "HilError", "HilRun", "RunOptions", "open_buses", "parse_bus", "prepared_build",
           "run"]

PROGRESS_EVERY_S = 0.25


class HilRun:
    """One HIL run. `run()` -> metrics dict; afterwards `series` holds the recorded time series and `rig`
    (also `daemon`, `plant`) the closed parts, for the report."""

    def __init__(self, scenario: Scenario | str, opts: RunOptions | None = None):
        self.sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.o = opts or RunOptions()
        if self.o.clock not in ("lockstep", "realtime"):
            raise HilError(f"--clock: got {self.o.clock!r}, expected lockstep or realtime")
        if self.o.serve and self.o.clock != "realtime":
            raise HilError("--serve runs in real time: drop --clock lockstep")
        if self.o.nodes not in ("thread", "process"):
            raise HilError(f"--nodes: got {self.o.nodes!r}, expected thread or process")
        if self.o.nodes == "process" and self.o.clock != "realtime":
            raise HilError("--nodes process runs in real time: add --clock realtime (lock-step across processes "
                           "is `amr-hil stepper`, used by the vcan tests)")
        self.build = prepared_build(self.sc, self.o)
        self.seed = self.sc.seed if self.o.seed is None else int(self.o.seed)
        if self.o.serve:  # an operator's session: as long as asked, else until interrupted
            self.duration = float(self.o.duration) if self.o.duration is not None else math.inf
        else:
            self.duration = float(self.o.duration if self.o.duration is not None else self.sc.duration_s)
        self.dt = 1.0 / self.build.rate_hz
        self.series: dict = {}
        self.metrics: dict = {}
        self.progress = self.o.progress if self.o.progress is not None else sys.stderr.isatty()
        self.rig = self.recorder = self.drive = self.soak = None
        self.announce = lambda lines: None  # --serve: shows the operator where the robot is
        self._last_progress = 0.0

    @property
    def daemon(self):
        return self.rig.daemon

    @property
    def plant(self):
        return self.rig.plant

    def run(self) -> dict:
        wall0 = time.monotonic()
        o = self.o
        xproc = o.nodes == "process"
        memtrace = None
        if o.soak and traced(o.trace_memory, "daemon"):
            from hil.results.memtrace import MemoryTrace

            memtrace = MemoryTrace()  # before the rig: its allocations are traced too
        self.rig = (XprocRig if xproc else Rig)(self.sc, self.build, o, self.seed)
        try:
            from hil.results import mcap as foxglove_mcap

            if xproc:  # recorded in the nodes' process
                self.recorder = RemoteRecorder()
            else:
                self.recorder = Recorder(self.build, self.rig.plant, keep_series=o.keep_series, max_record=o.max_record,
                                         on_sample=lambda doc: foxglove_mcap.tap(self, doc),
                                         every_s=REALTIME_EVERY_S if o.clock == "realtime" else 0.0)
            lockstep = o.clock == "lockstep"
            self.soak = Soak(self.rig, self.sc.trajectory, lockstep, o.rss_every_s, warmup_s=o.warmup_s,
                             memtrace=memtrace) if o.soak else None
            kw = {"announce": self.announce} if o.serve else {}
            drive = Serve if o.serve else CrossProcess if xproc else Lockstep if lockstep else Realtime
            self.drive = drive(self.rig, self.recorder, o, self.sc.trajectory, self.duration, soak=self.soak,
                               progress=self._progress, **kw)
            if o.start_gate is not None:  # one of several runs (hil.studies.fleet): loops when every rig is open
                o.start_gate.wait_loops()
            self.drive.run()
            if o.serve:
                self.duration = self.drive.t_served
            elif lockstep:  # shorter than asked when the run ended on a stop (RunOptions.end_on_stop)
                self.duration = self.drive.duration
            self.series = self.recorder.arrays()
            self.metrics = self._metrics(time.monotonic() - wall0)
        finally:
            self.rig.close()
        if o.report_dir:
            from hil.results.report import write_report

            self.metrics["report"] = write_report(self, o.report_dir)
        return self.metrics

    def _metrics(self, wall: float) -> dict:
        return run_metrics(self, wall)

    def _progress(self, tau: float, final: bool = False) -> None:
        if not self.progress:
            return
        now = time.monotonic()
        if not final and now - self._last_progress < PROGRESS_EVERY_S:
            return
        self._last_progress = now
        d = self.rig.daemon
        st = d.stats
        msg = (f"\r[amr-hil] {self.sc.name} {self.o.clock} t={tau:6.2f}/{self.duration:.1f} s  "
               f"state={d.state:<8} mode={d.table.label(d.mode)[:14]:<14} ticks={st['ticks']} overruns={st['overruns']}")
        sys.stderr.write(msg + ("\n" if final else ""))
        sys.stderr.flush()


def run(scenario: str | Scenario = "paper", **kw) -> dict:
    """Convenience: HilRun(scenario, RunOptions(**kw)).run()."""
    return HilRun(scenario, RunOptions(**kw)).run()
