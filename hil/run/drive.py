"""What the lock-step and the real-time drivers share: the motion's start and the figures the metrics read.

  t_start  the daemon's clock time of the start (its `t_start`)
  tau      motion time of the latest sample (clock - t_start)
  w_start  the plant's head pose at the start (the HIL's own reference w_d starts there)
  replies  the daemon's replies to the trajectory and start commands
  trips    every transition out of RUNNING (`hil.results.attribution.TripLog`; polled by the drivers)
"""
from __future__ import annotations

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

    def _begin_motion(self) -> None:
        """The obstacles move from now on; what was recorded before the start is dropped."""
        self.rig.freeze_obstacles(False)
        self.w_start = self.rig.plant.w()
        self.recorder.clear()
