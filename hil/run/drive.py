"""What the lock-step and the real-time drivers share: the motion's start and the figures the metrics read.

  t_start  the daemon's clock time of the start (its `t_start`)
  tau      motion time of the latest sample (clock - t_start)
  w_start  the plant's head pose at the start (the HIL's own reference w_d starts there)
  replies  the daemon's replies to the trajectory and start commands
  trips    every transition out of RUNNING (`hil.results.attribution.TripLog`; polled by the drivers)
"""
from __future__ import annotations

import time

from hil.results.attribution import TripLog
from hil.run.options import HilError


class Drive:
    def __init__(self, rig, recorder, opts, trajectory: dict, duration: float, soak=None, progress=None):
        self.rig, self.recorder, self.opts = rig, recorder, opts
        self.trajectory, self.duration, self.soak = trajectory, duration, soak
        self.progress = progress or (lambda tau, final=False: None)
        self.dt = 1.0 / rig.build.rate_hz
        self.t_start: float | None = None
        self.tau = 0.0
        self.w_start = None
        self.replies: dict = {"trajectory": None, "start": None}
        self.ack_timeouts = 0  # lock-step handshakes that ran into their timeout
        self.trips = TripLog(rig.daemon)
        self.canary = None  # real time: the in-process stall witness (hil.results.attribution.Canary)
        self.cyclictest = None
        self.cyclictest_result: dict | None = None
        self.t_end: float | None = None  # real time: the end of the measured run (time.monotonic)

    def _check_started(self) -> None:
        d = self.rig.daemon
        if d.state != "RUNNING":
            raise HilError(f"daemon did not start: trajectory reply {self.replies['trajectory']}, start reply "
                           f"{self.replies['start']}, state {d.state}, faults {d.faults}")

    def _command_start(self) -> None:
        """After the preroll, the operator's trajectory and start (real time); `t_start` is the daemon's start
        on its clock. HilError when the daemon did not start."""
        rig = self.rig
        time.sleep(self.opts.preroll_s)
        self.replies["trajectory"] = rig.command("trajectory", self.trajectory)
        self.replies["start"] = rig.command("start", b"")
        self._check_started()
        t0 = rig.daemon.t_start
        self.t_start = t0 if t0 is not None else rig.clock.now()

    def _clear_daemon_figures(self) -> None:
        """The daemon's lateness, pose->CAN, tick duration and split from now on (the motion only)."""
        d = self.rig.daemon
        d.loop.lateness.clear()
        d.pose_to_can.clear()
        d.tick_ring.clear()
        d.split.clear()

    def _begin_motion(self) -> None:
        """The obstacles move from now on; what was recorded before the start is dropped."""
        self.rig.freeze_obstacles(False)
        self.w_start = self.rig.plant.w()
        self.recorder.clear()
