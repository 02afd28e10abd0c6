"""`amrctl commission`: the commissioning procedure (amrd.commission) on the robot's CAN bus, in real time.

The daemon must be stopped: this process is the bus master while it runs (a foreign Sync / Command stops it
before anything moves). The bus comes from the build file's `can` section (python-can; udp_multicast is
refused), or --can-interface / --can-channel. The master's clock is time.monotonic: each period is slept
to its deadline (`RealtimeWait`), and the whole run is bounded by the procedure's own worst case. With
--pose the head pose comes from the robot's zenoh pose stream (amrctl's connection flags), fresh within
safety.pose_timeout_s. Output: the per-segment report, then the calibrated build as a unified diff against the
operator's file, written as a NEW file with --out (never over an existing one). docs/commissioning.md.
"""
from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from importlib import resources
from pathlib import Path

from amrd.ctl.link import EXIT_ERR, EXIT_OK, EXIT_UNREACHABLE, EXIT_USAGE, CtlError
from amrd import payloads
from amrd.build.config import load_build
from amrd.build.schema import ConfigError
from amrd.commission import analysis, report
from amrd.commission.master import Master
from amrd.commission.procedure import Abort
from amrd.commission.procedure import Procedure
from amrd.io.can.link import CanSetupError, open_bus

REALTIME_SLACK = 1.5  # the real-time run may take this many times the procedure's worst case (a loaded host)


def add_parser(sub) -> None:
    cm = sub.add_parser("commission", help="commission the robot on its CAN bus (daemon stopped): find miswiring, "
                                           "write a calibrated build file")
    cm.add_argument("--build", required=True, metavar="NAME|FILE", help="the robot's build file (or a shipped name)")
    cm.add_argument("--can-interface", metavar="X", help="python-can interface (default: the build's can.interface)")
    cm.add_argument("--can-channel", metavar="Y", help="CAN channel (default: the build's can.channel)")
    cm.add_argument("--out", metavar="FILE", help="write the calibrated build to FILE (a new file; never overwritten)")
    cm.add_argument("--pose", action="store_true",
                    help="read the head pose stream amr/R/pose over zenoh (needed to check the node mapping and "
                         "the wheel directions)")
    cm.add_argument("--json", action="store_true", help="print the analysis as JSON instead of the table")


class RealtimeWait:
    """The master's wait(dt) on the host's monotonic clock: sleeps to the next period's deadline (never more
    than one period at once; after a stall of several periods the schedule restarts instead of bursting), and
    raises the procedure's Abort once when the operator interrupts or the time bound `budget_s` is spent."""

    def __init__(self, budget_s: float, clock=time.monotonic, sleep=time.sleep):
        self.clock, self.sleep = clock, sleep
        self.end = clock() + budget_s
        self.budget_s = budget_s
        self.next: float | None = None
        self.interrupted = False
        self._raised = False
        self.late_periods = 0

    def __call__(self, dt: float) -> None:

        now = self.clock()
        if self.next is None or now - self.next > 5 * dt:
            if self.next is not None:
                self.late_periods += 1
            self.next = now
        self.next += dt
        left = self.next - self.clock()
        if left > 0:
            self.sleep(min(left, dt))
        if not self._raised and (self.interrupted or self.clock() > self.end):
            self._raised = True
            raise Abort("interrupted by the operator" if self.interrupted else
                        f"took longer than {self.budget_s:.0f} s (the host is too loaded for the real-time master)")


class PoseTap:
    """The latest head pose of the zenoh stream, with its receive time; `fresh()` -> (x, y, theta) or None."""

    def __init__(self, max_age_s: float, clock=time.monotonic):
        self.max_age_s, self.clock = max_age_s, clock
        self.latest = None  # (monotonic receive time, w)
        self.rejected = 0
        self.last_error = ""

    def on_sample(self, key: str, raw: bytes) -> None:

        try:
            doc = payloads.parse_pose(raw)
        except payloads.PayloadError as e:
            self.rejected += 1
            self.last_error = str(e)
            return
        self.latest = (self.clock(), tuple(float(x) for x in doc["w"]))

    def fresh(self):
        got = self.latest
        if got is None or self.clock() - got[0] > self.max_age_s:
            return None
        return got[1]

    def wait_first(self, timeout: float) -> bool:
        end = self.clock() + timeout
        while self.clock() < end:
            if self.fresh() is not None:
                return True
            time.sleep(0.02)
        return self.fresh() is not None


def _build_text(arg: str) -> tuple[str, str]:
    """(the build file's text, its name in the diff): a file path, or a shipped build's file."""
    p = Path(arg)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p.read_text(encoding="utf-8"), str(p)
    f = resources.files("amrd.build") / "builds" / f"{arg}.yaml"
    return f.read_text(encoding="utf-8"), f"build {arg}"


def _check_out(out: str | None) -> None:
    if out is None:
        return
    p = Path(out)
    if p.exists():
        raise CtlError(f"--out {out}: the file exists; commission writes a new file (give another name)", EXIT_USAGE)
    if not p.parent.is_dir():
        raise CtlError(f"--out {out}: folder {p.parent} does not exist", EXIT_USAGE)


@contextlib.contextmanager
def _interrupts(waiter: RealtimeWait):
    """Ctrl-C / SIGTERM stop the motion through the procedure (every node disabled and grounded), not by
    killing the process between two frames; only when this is the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum, frame):
        waiter.interrupted = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_commission(a, target_fn, out, err) -> int:
    """Exit 0: commissioned, calibration verified; 1: stopped (nothing written) or the calibration is marked
    unverified (written: the daemon then refuses start unless forced); 2: usage; 3: no zenoh for --pose."""

    try:
        build = load_build(a.build)
        old_text, label = _build_text(a.build)
    except ConfigError as e:
        raise CtlError(f"--build: {str(e).splitlines()[0]}", EXIT_USAGE) from None
    except (OSError, UnicodeDecodeError) as e:
        raise CtlError(f"--build {a.build}: cannot read it ({getattr(e, 'strerror', None) or e})", EXIT_USAGE) from None
    _check_out(a.out)
    tap = None
    with contextlib.ExitStack() as stack:
        if a.pose:
            from amrd.ctl.link import Link

            try:
                link = stack.enter_context(Link(target_fn()))
            except CtlError as e:
                raise CtlError(f"--pose: {e}", e.code) from None
            tap = PoseTap(build.safety.pose_timeout_s)
            link.subscribe("pose", tap.on_sample)
            if not tap.wait_first(max(1.0, 5 * build.safety.pose_timeout_s)):
                why = f" (last sample rejected: {tap.last_error})" if tap.rejected else ""
                raise CtlError(f"--pose: no fresh pose on amr/{a.robot}/pose{why}: start the mocap, check -e / "
                               f"--robot, or commission without --pose", EXIT_UNREACHABLE)
        try:
            bus = open_bus(build.section("can"), a.can_interface, a.can_channel)
        except CanSetupError as e:  # the bus as configured cannot be used: a usage error, as for amrd run
            raise CtlError(str(e).splitlines()[0], EXIT_USAGE) from None
        stack.callback(bus.shutdown)
        proc_probe = Procedure(build, None, pose=tap.fresh if tap is not None else None)
        waiter = RealtimeWait(REALTIME_SLACK * proc_probe.max_duration_s() + 2.0)
        master = Master(bus, build.rate_hz, waiter, clock=time.monotonic, fd=bool(build.can.fd))
        proc = Procedure(build, master, pose=tap.fresh if tap is not None else None)
        print(f"commissioning {build.name} ({build.n} segments) on {a.can_interface or build.can.interface}:"
              f"{a.can_channel or build.can.channel}, {'with' if tap else 'without'} the pose stream; "
              f"at most {waiter.budget_s:.0f} s (Ctrl-C stops and grounds every node)", file=err)
        with _interrupts(waiter):
            res = proc.run()
    result = analysis.analyse(build, res)
    result["result"] = res.to_dict()
    if a.json:
        print(json.dumps(result, indent=2, default=str), file=out)
    else:
        print(report.text(result), file=out)
        print(f"wall time {res.wall_s:.1f} s", file=out)
    if res.aborted:
        print(f"amrctl commission: stopped: {res.aborted}; every node was left disabled and grounded, nothing written",
              file=err)
        return EXIT_ERR
    new, diff = report.calibrated_text(old_text, label, result["calibration"])
    if not a.json:
        print(diff, file=out, end="" if diff.endswith("\n") else "\n")
    if a.out:
        try:
            report.write_new(a.out, new)
        except FileExistsError:
            raise CtlError(f"--out {a.out}: the file appeared while commissioning; nothing written (give another "
                           f"name)", EXIT_ERR) from None
        except OSError as e:
            raise CtlError(f"--out {a.out}: cannot write it ({e.strerror or e})", EXIT_ERR) from None
        print(f"calibrated build written to {a.out}: check it (amrd check-config {a.out}) and install it as the "
              f"daemon's build (amrd run --config FILE) after reading the diff", file=err)
    else:
        print("nothing written: give --out FILE to write the calibrated build", file=err)
    if not result["calibration"]["verified"]:
        print("calibration marked unverified: the daemon refuses start on it unless start {\"force\": true}",
              file=err)
        return EXIT_ERR
    return EXIT_OK
