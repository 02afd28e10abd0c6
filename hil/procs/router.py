"""A zenoh router for the tests and the HIL fleet: zenoh-python's own session in `router` mode, in a
subprocess of ours (so that a test can kill it by its pid), listening on tcp/127.0.0.1:PORT only, no
scouting, optionally with the robots' access control (a JSON5 file such as systemd/zenoh-robot.json5:
its usrpwd dictionary and access_control apply on the router; mode, listen, connect and scouting are
set here). Where a standalone `zenohd` runs, point the robots and amrctl at it instead (docs/fleet.md).

    r = RouterProcess(port).start()   # returns when the router listens (bounded wait)
    r.pid, r.endpoint, r.stats()      # stats: telemetry samples (amr/*/state) it routed
    r.kill()                          # SIGKILL by pid (the router-loss test), r.start() again
    r.stop()                          # stdin closed: the child exits (it also exits if we die)

The child (`python -m hil.procs.router --listen EP [--connect EP] [--acl FILE]`) prints one line
`ready ZID` once it listens, answers a `stats` line on stdin with one JSON line, and exits at the end
of stdin. The message rate is counted by a subscriber of the router's own session on the robots'
telemetry (the key every control room subscribes anyway, so routing does not change).
"""
from __future__ import annotations

import argparse
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time

from amrd.build.endpoints import endpoint_problem
from amrd.io.zenoh.config import ZenohConfigError, ZenohOpenError, open_session
from amrd.io.zenoh.config import free_port
from amrd.io.zenoh.config import make_config

READY_TIMEOUT_S = 15.0
# the robots' telemetry (not amr/*/event: a subscriber of the router's own would make a daemon's event publisher
# look matched before the control room's subscriber is back after an outage, see amrd.io.zenoh.link)
COUNTED_KEYS = ("amr/*/state",)


class RouterError(RuntimeError):
    """The router cannot be started or does not answer (one line)."""


def loopback_problem(ep: str) -> str | None:
    p = endpoint_problem(ep)
    if p:
        return p
    if not ep.startswith("tcp/127.0.0.1:"):
        return f"endpoint {ep!r}: the HIL's router listens on loopback only (tcp/127.0.0.1:PORT); use zenohd elsewhere"
    return None


def router_config(listen, connect=(), acl_file: str | None = None):
    """The router's zenoh.Config: `acl_file` first (auth, access control), then mode/endpoints/scouting."""

    conf = make_config(mode="router", listen=list(listen), connect=list(connect), config_file=acl_file,
                       reconnect_max_s=0.5)
    return conf


class RouterProcess:
    def __init__(self, port: int | None = None, acl_file: str | None = None, connect=(), python: str | None = None):

        self.port = int(port) if port is not None else free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.acl_file = acl_file
        self.connect = tuple(connect)
        self.python = python or sys.executable
        self.proc: subprocess.Popen | None = None
        self.zid = ""
        self.starts = 0
        self._lock = threading.Lock()

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self) -> "RouterProcess":
        if self.running:
            return self
        cmd = [self.python, "-m", "hil.procs.router", "--listen", self.endpoint]
        for ep in self.connect:
            cmd += ["--connect", ep]
        if self.acl_file:
            cmd += ["--acl", self.acl_file]
        env = dict(os.environ)
        here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # this checkout's hil/ and amrd/ first
        env["PYTHONPATH"] = here + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env)
        line = self._readline(READY_TIMEOUT_S)
        if not line.startswith("ready"):
            err = self._drain_stderr()
            self.kill()
            raise RouterError(f"zenoh router on {self.endpoint} did not start: {err or line or 'no answer'}")
        self.zid = line.split()[1] if len(line.split()) > 1 else ""
        self.starts += 1
        return self

    def _readline(self, timeout: float) -> str:
        end = time.monotonic() + timeout
        out = self.proc.stdout
        while time.monotonic() < end:
            r, _, _ = select.select([out], [], [], max(0.0, min(0.2, end - time.monotonic())))
            if r:
                return out.readline().strip()
            if self.proc.poll() is not None:
                return ""
        return ""

    def _drain_stderr(self) -> str:
        try:
            r, _, _ = select.select([self.proc.stderr], [], [], 0.5)
            text = self.proc.stderr.read() if r and self.proc.poll() is not None else ""
        except Exception:
            text = ""
        lines = [x for x in (text or "").splitlines() if x.strip()]
        return lines[-1] if lines else ""

    def stats(self, timeout: float = 3.0) -> dict:
        """{"samples": n, "elapsed_s": s} from the child (counted since it started)."""
        with self._lock:
            if not self.running:
                raise RouterError(f"zenoh router on {self.endpoint} is not running")
            self.proc.stdin.write("stats\n")
            self.proc.stdin.flush()
            line = self._readline(timeout)
        try:
            return json.loads(line)
        except ValueError:
            raise RouterError(f"zenoh router on {self.endpoint}: no stats answer") from None

    def kill(self) -> None:
        """SIGKILL the child by its pid (an abrupt router loss) and reap it."""
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
        try:
            p.wait(timeout=5.0)
        finally:
            self._close_pipes(p)
            self.proc = None

    def stop(self, timeout: float = 5.0) -> None:
        """End of stdin: the child closes its session and exits; SIGKILL if it does not within `timeout`."""
        p = self.proc
        if p is None:
            return
        try:
            p.stdin.close()
        except Exception:
            pass
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            return
        self._close_pipes(p)
        self.proc = None

    @staticmethod
    def _close_pipes(p) -> None:
        for f in (p.stdin, p.stdout, p.stderr):
            try:
                f.close()
            except Exception:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


# ---------------------------------------------------------------- the child process
def _child(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.procs.router", description="zenoh router for the HIL (loopback)")
    p.add_argument("--listen", action="append", required=True)
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--acl", default=None, help="JSON5 zenoh config with transport/auth and access_control")
    a = p.parse_args(argv)
    for ep in a.listen:
        why = loopback_problem(ep)
        if why:
            print(f"hil.procs.router: --listen: {why}", file=sys.stderr)
            return 2

    try:
        conf = router_config(a.listen, a.connect, a.acl)
        session = open_session(conf, a.connect, a.listen)
    except (ZenohConfigError, ZenohOpenError) as e:
        print(f"hil.procs.router: {e}", file=sys.stderr)
        return 2
    count = [0]

    def on_sample(_sample) -> None:
        count[0] += 1

    subs = [session.declare_subscriber(k, on_sample) for k in COUNTED_KEYS]
    t0 = time.monotonic()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    print(f"ready {session.zid()}", flush=True)
    try:
        for line in sys.stdin:  # the parent's pipe: ends when the parent closes it or dies
            if line.strip() == "stats":
                el = time.monotonic() - t0
                print(json.dumps({"samples": count[0], "elapsed_s": el, "zid": str(session.zid())}), flush=True)
    finally:
        for s in subs:
            try:
                s.undeclare()
            except Exception:
                pass
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(_child())
