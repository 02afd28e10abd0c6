"""Cross-process lock-step: the unchanged daemon in its own process, stepped by the HIL over a pipe.

Why: on SocketCAN (vcan0) the daemon and the HIL run in separate processes, as on the robot, but a lock-step
run still needs the daemon's clock to move only when the HIL says so. The daemon process runs
`amr-hil stepper --build-doc JSON --bus socketcan:vcan0 --zenoh-port P` (the prepared build document on
the command line, so the process needs no writable file system — the vcan guest's is read-only): a `Daemon` on a `SteppedClock`, its CAN
bus on the channel, its zenoh session listening on tcp/127.0.0.1:P. It reads one JSON request per line on
stdin and answers one JSON line on stdout:

  {"op": "tick", "t": T, "pose_seq": k, "obs_seq": j}
        wait (bounded) until the daemon's zenoh link holds pose sample k or newer (and obstacle sample j,
        if given; `hil.run.handshake`),
        set the clock to T, run one daemon.tick(); reply {"ok", "state", "ticks", "faults", "u", "lifted",
        "mode", "acked"}.
  {"op": "cmd", "verb": V, "payload": {...}}   daemon.handle_command -> {"ok", "reply"}
  {"op": "status"}                              daemon.status()
  {"op": "quit"}                                daemon.close(), exit 0

Only the clock crosses the pipe; CAN frames go over the real socket and poses over zenoh, so the data paths
are the production ones. The client (`StepperClient`) starts the process, bounds every wait, and stops the
process by its pid.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time


def main(args) -> int:
    import numpy as np

    from amrd.build.config import load_build
    from amrd.io.zenoh.config import loopback
    from amrd.runtime.clock import SteppedClock, TiedWallClock
    from amrd.runtime.daemon import Daemon

    from amrd.io.links import make_daemon
    from hil.run.handshake import wait_until_held
    from hil.run.options import parse_bus

    if args.build_doc:
        from amrd.build.config import parse_build

        build = parse_build(json.loads(args.build_doc), "stepper --build-doc")
    else:
        build = load_build(args.build)
    iface, chan = parse_bus(args.bus)
    import can

    kw = {"fd": True} if build.can.fd else {}
    bus = can.Bus(interface=iface, channel=chan, **kw) if iface == "socketcan" else None
    if bus is None:
        print(json.dumps({"ok": False, "error": "stepper needs --bus socketcan:CHANNEL"}), flush=True)
        return 2
    clock = SteppedClock(0.0)
    d = make_daemon(build, clock=clock, can_bus=bus, zenoh_config=loopback(args.zenoh_port, listen=True),
               wall_clock=TiedWallClock(clock))  # the HIL's mocap stamps on the same virtual UNIX time
    d.open()
    out = sys.stdout
    out.write(json.dumps({"ok": True, "ready": True, "pid": os.getpid()}) + "\n")
    out.flush()

    def _f(x):
        return [float(v) for v in np.asarray(x, dtype=float).ravel()]

    try:
        for line in sys.stdin:
            try:
                req = json.loads(line)
            except ValueError:
                out.write(json.dumps({"ok": False, "error": "bad json"}) + "\n")
                out.flush()
                continue
            op = req.get("op")
            if op == "tick":
                acked = wait_until_held(d.net, int(req.get("pose_seq") or 0), int(req.get("obs_seq") or 0),
                                        float(req.get("ack_timeout", 5.0)))
                clock.set(max(clock.now(), float(req["t"])))
                d.tick()
                rep = {"ok": True, "state": d.state, "ticks": d.ticks, "faults": list(d.faults), "u": _f(d.u),
                       "lifted": [bool(x) for x in d.lifted], "mode": int(d.mode), "acked": acked,
                       "has_pose": d.w is not None,
                       "feedback": bool(d.reading is not None and np.isfinite(d.reading.phi).all())}
            elif op == "cmd":
                payload = json.dumps(req.get("payload") or {}).encode()
                rep = {"ok": True, "reply": json.loads(d.handle_command(req["verb"], payload))}
            elif op == "status":
                rep = {"ok": True, "status": d.status()}
            elif op == "quit":
                break
            else:
                rep = {"ok": False, "error": f"unknown op {op!r}"}
            out.write(json.dumps(rep, default=str) + "\n")
            out.flush()
    finally:
        d.close()
        bus.shutdown()
    return 0


class StepperClient:
    """Starts the daemon process and steps it. Every call is bounded by `timeout` seconds."""

    def __init__(self, build, bus: str, zenoh_port: int, timeout: float = 60.0, startup_timeout: float = 600.0):
        self.timeout = timeout
        cmd = [sys.executable, "-m", "hil.cli", "stepper", "--build-doc", json.dumps(build.raw), "--bus", bus,
               "--zenoh-port", str(zenoh_port)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1)
        self._err_tail: list[str] = []
        # drain stderr in a thread (bounded tail kept), so a chatty child never blocks and no file is needed
        self._err_thread = threading.Thread(target=self._drain_err, name="stepper-stderr", daemon=True)
        self._err_thread.start()
        t0 = time.monotonic()
        first = self._read(startup_timeout)  # imports + Daemon.open: minutes in a software-emulated guest
        self.startup_s = time.monotonic() - t0
        if not first.get("ready"):
            raise RuntimeError(f"stepper did not start: {first}")

    def _drain_err(self) -> None:
        for line in self.proc.stderr:
            self._err_tail.append(line)
            del self._err_tail[:-200]

    def _read(self, timeout: float | None = None) -> dict:
        import selectors

        timeout = self.timeout if timeout is None else timeout
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout):
            raise TimeoutError(f"daemon process did not answer within {timeout} s: {''.join(self._err_tail)[-1500:]}")
        line = self.proc.stdout.readline()
        if not line:
            self._err_thread.join(timeout=2.0)
            err = "".join(self._err_tail)
            raise RuntimeError(f"daemon process ended (rc={self.proc.poll()}): {err[-2000:]}")
        return json.loads(line)

    def request(self, **req) -> dict:
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        return self._read()

    def tick(self, t: float, pose_seq: int = 0, obs_seq: int = 0) -> dict:
        return self.request(op="tick", t=t, pose_seq=pose_seq, obs_seq=obs_seq)

    def command(self, verb: str, payload: dict | None = None) -> dict:
        return self.request(op="cmd", verb=verb, payload=payload or {})["reply"]

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                try:
                    self.proc.stdin.write(json.dumps({"op": "quit"}) + "\n")
                    self.proc.stdin.flush()
                except (BrokenPipeError, OSError):
                    pass
                try:
                    self.proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    self.proc.terminate()  # by pid: Popen.terminate signals this child only
                    try:
                        self.proc.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        self.proc.kill()
                        self.proc.wait(timeout=5)
        finally:
            for s in (self.proc.stdin, self.proc.stdout):
                try:
                    s.close()
                except Exception:
                    pass
