"""Lock-step: the daemon on an `amrd.runtime.clock.SteppedClock`, one control period per `tick()`:

  (1) apply the faults due, (2) let the mocap publish what is due and wait (bounded) until the daemon's
  zenoh link holds it (`hil.run.handshake`), (3) `daemon.tick()` (read -> update -> write: commands + SYNC),
  (4) let the virtual nodes handle the frames — at the SYNC the plant is advanced to the SYNC's time under
  the previous commands, the new commands are applied and the feedback sent —, (5) record the daemon's
  telemetry beside the plant's ground truth, (6) advance the clock by one period.

With `RunOptions.end_on_stop` the run ends after the first tick that leaves the daemon out of RUNNING (its
`duration` is then the motion time run).

Selection runs inline (`prepared_build`), so a run is a deterministic function of the scenario and the
seed, and faster than real time."""
from __future__ import annotations

import time

from hil.run.drive import Drive
from hil.run.handshake import wait_until_held
from hil.run.options import HilError

CONNECT_TIMEOUT_S = 10.0


class Lockstep(Drive):
    def run(self) -> None:
        self._connect_mocap()
        self._preroll_and_start()
        wall0 = time.monotonic()
        n = int(round(self.duration / self.dt))
        for i in range(n):
            self.tick()
            self.progress(self.tau)
            self.trips.poll()
            if self.soak is not None:
                self.soak.sample(time.monotonic() - wall0, self.rig.clock.now() - self.t_start)
            if self.opts.end_on_stop and self.rig.daemon.state != "RUNNING" and i + 1 < n:
                self.duration = (i + 1) * self.dt  # the motion time run
                break
        self.progress(self.tau, final=True)
        self.trips.poll()

    def tick(self) -> None:
        rig = self.rig
        now = rig.clock.now()
        if self.t_start is not None:
            self.tau = now - self.t_start
            rig.faults.update(self.tau, now)
        before_p, before_o = rig.mocap.seq, rig.mocap.obs_seq
        rig.mocap.update(now)
        if rig.mocap.seq != before_p or rig.mocap.obs_seq != before_o:
            obs = rig.mocap.obs_seq if rig.mocap.obs_seq != before_o else 0
            if not wait_until_held(rig.daemon.net, rig.mocap.seq, obs, self.opts.ack_timeout_s):
                self.ack_timeouts += 1
        rig.daemon.tick()
        if self.opts.bus == "virtual":
            rig.nodes.pump(now)
        else:  # a real socket: the frames arrive asynchronously; wait (bounded) for this tick's SYNC
            rig.nodes.wait_sync(lambda: now, timeout=2.0)
            rig.nodes.pump(now)
        self.recorder.record(self.tau, rig.daemon.last_telemetry)
        rig.clock.advance(self.dt)

    def _connect_mocap(self) -> None:
        """Sample 0 until the daemon's subscriber has it (zenoh route establishment, wall time)."""
        rig = self.rig
        want_obs = rig.plant.obstacle_positions().shape[0] > 0
        end = time.monotonic() + CONNECT_TIMEOUT_S
        while time.monotonic() < end:
            rig.mocap.publish_initial()
            time.sleep(0.02)
            net = rig.daemon.net
            if net.latest_pose() is not None and (not want_obs or net.latest_obstacles() is not None):
                return
        raise HilError(f"the daemon did not receive the mocap's samples over zenoh within {CONNECT_TIMEOUT_S:g} s")

    def _preroll_and_start(self) -> None:
        """IDLE: ticks until the daemon has a pose and every node's feedback, then trajectory + start."""
        rig, rate = self.rig, self.rig.build.rate_hz
        d = rig.daemon
        max_ticks = int(max(self.opts.preroll_s, 3.0) * rate) + 200
        min_ticks = int(self.opts.preroll_s * rate)
        for i in range(max_ticks):
            self.tick()
            if i >= min_ticks and rig.daemon_ready():
                break
        else:
            raise HilError(f"daemon not ready after {max_ticks} ticks: state {d.state}, faults {d.faults}, "
                           f"pose {'yes' if d.w is not None else 'no'}")
        self.replies["trajectory"] = rig.command("trajectory", self.trajectory)
        self.tick()
        self.replies["start"] = rig.command("start", b"")
        self.tick()  # the start is applied in this tick
        self._check_started()
        self.t_start = d.t_start if d.t_start is not None else rig.clock.now() - self.dt
        self._begin_motion()
