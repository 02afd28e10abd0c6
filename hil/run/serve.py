"""`amr-hil run --serve`: the simulated robot as a live robot for an operator (real time).

The daemon listens on the given loopback endpoint, the nodes and the mocap run as in a real-time run, and
nothing is commanded: once the daemon has a pose and every node's feedback, the endpoint is announced and
the daemon waits in IDLE for `amrctl` (trajectory, start, stop, estop, reset, monitor, record, foxglove).
The scenario's obstacles stay where they are until the daemon first enters RUNNING; from then on they move
and the run is recorded as running extrema (bounded memory: a session may last for hours). The session
ends after `--duration` seconds, at Ctrl-C or at SIGTERM.
"""
from __future__ import annotations

import re
import time

from hil.run.options import HilError
from hil.run.realtime import READY_TIMEOUT_S, Realtime

# loopback only: the HIL never listens on a routable address
_LOOPBACK = re.compile(r"^tcp/(127\.\d{1,3}\.\d{1,3}\.\d{1,3}|localhost|\[::1\]):(\d{1,5})$")


def parse_listen(ep: str) -> tuple[str, int]:
    """--listen tcp/127.0.0.1:PORT -> (host, port); HilError naming the expected form otherwise."""
    m = _LOOPBACK.match(ep or "")
    if not m or not 0 < int(m.group(2)) <= 65535:
        raise HilError(f"--listen: got {ep!r}, expected a loopback endpoint tcp/127.0.0.1:PORT with PORT in "
                       f"1..65535 (e.g. tcp/127.0.0.1:7447)")
    host = m.group(1)
    return ("127.0.0.1" if host == "localhost" else host), int(m.group(2))


def banner(endpoint: str, robot: str, build: str, scenario: str, duration: float | None,
           user: str | None = None) -> list[str]:
    """What the operator reads when the robot is up: where it is and the first commands to try, with every flag
    amrctl needs to reach it (endpoint, no scouting: the robot is on loopback only, robot name, the user)."""
    until = f"for {duration:g} s" if duration is not None else "until Ctrl-C"
    ctl = f"amrctl -e {endpoint} --no-multicast-scouting -r {robot}" + (
        f" --user {user} --password-file FILE" if user else "")
    return [f"amr-hil: robot {robot} ({build}, scenario {scenario}) is up on {endpoint}, daemon IDLE; serving {until}",
            f"amr-hil: try: {ctl} status ; {ctl} trajectory paper ; {ctl} start"]


class Serve(Realtime):
    """The real-time driver without a scripted start: `announce(lines)` is called once the daemon is ready."""

    def __init__(self, *a, announce=None, **kw):
        super().__init__(*a, **kw)
        self.announce = announce or (lambda lines: None)
        self.t_served = 0.0  # wall seconds served (the session's length)

    def run(self) -> None:
        try:
            super().run()
        except KeyboardInterrupt:  # Ctrl-C / SIGTERM: the operator ends the session (the parts are closed)
            pass

    def _start(self) -> None:
        rig = self.rig
        if not rig.wait_daemon_ready(READY_TIMEOUT_S):
            d = rig.daemon
            raise HilError(f"daemon not ready after {READY_TIMEOUT_S:g} s: state {d.state}, faults {d.faults}, "
                           f"pose {'yes' if d.w is not None else 'no'}")
        self._t0 = time.monotonic()
        self.announce(banner(rig.endpoint, rig.build.zenoh.robot, rig.build.name, rig.sc.name,
                             None if self.duration == float("inf") else self.duration, rig.opts.zenoh_user))

    def _poll(self) -> None:
        """The first RUNNING the operator commands begins the motion (obstacles move, recording starts)."""
        rig = self.rig
        self.t_served = time.monotonic() - self._t0
        if self.t_start is None and rig.daemon.state == "RUNNING":
            t0 = rig.daemon.t_start
            with rig.lock:
                self.t_start = t0 if t0 is not None else rig.clock.now()
                self._begin_motion()
                self.telemetry.clear()
