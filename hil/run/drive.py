"""What the lock-step and the real-time drivers share: the motion's start and the figures the metrics read.

  t_start  the daemon's clock time of the start (its `t_start`)
  tau      motion time of the latest sample (clock - t_start)
  w_start  the plant's head pose at the start (the HIL's own reference w_d starts there)
  replies  the daemon's replies to the trajectory and start commands (start_refusals: the refused starts before)
  trips    every transition out of RUNNING (`hil.results.attribution.TripLog`; polled by the drivers)
"""
from __future__ import annotations

import time

from hil.results.attribution import TripLog
from hil.run.options import HilError

START_RETRY_S = 5.0  # real time: a refused start is sent again for this long (Drive.start_command)
START_RETRY_PAUSE_S = 0.2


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
        self.start_refusals: list = []  # real time: the daemon's refusals of `start` before one held
        self.ack_timeouts = 0  # lock-step handshakes that ran into their timeout
        self.trips = TripLog(rig.daemon)
        self.canary = None  # real time: the in-process stall witness (hil.results.attribution.Canary)
        self.cyclictest = None
        self.cyclictest_result: dict | None = None
        self.t_end: float | None = None  # real time: the end of the measured run (time.monotonic)

    def start_command(self) -> dict:
        """`start`, sent again while the daemon refuses it, for at most START_RETRY_S: as an operator does when
        a start is refused for what clears by itself (a pose gap or a node's late heartbeat while the host is
        starved). Each refusal is kept in `start_refusals`; a cause that persists still ends in HilError. The
        real-time drivers' (hil.run.realtime, hil.run.xproc); lock-step starts once (its time does not pass)."""
        rig = self.rig
        end = time.monotonic() + START_RETRY_S
        rep = rig.command("start", b"")
        while not rep.get("ok") and time.monotonic() < end:
            self.start_refusals.append(rep.get("error"))
            time.sleep(START_RETRY_PAUSE_S)
            rig.wait_daemon_ready(max(0.0, end - time.monotonic()))
            rep = rig.command("start", b"")
        return rep

    def _check_started(self) -> None:
        d = self.rig.daemon
        if d.state != "RUNNING":
            refused = self.start_refusals
            before = f" (refused before: {refused})" if refused else ""
            raise HilError(f"daemon did not start: trajectory reply {self.replies['trajectory']}, start reply "
                           f"{self.replies['start']}{before}, state {d.state}, faults {d.faults}")

    def _begin_motion(self) -> None:
        """The obstacles move from now on; what was recorded before the start is dropped."""
        self.rig.freeze_obstacles(False)
        self.w_start = self.rig.plant.w()
        self.recorder.clear()
