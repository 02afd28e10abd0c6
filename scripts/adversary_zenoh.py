"""Adversarial probes of the zenoh side of amrd (stale poses, the ACL, a second daemon, CLI errors), loopback only.

    PYTHONPATH=. python scripts/adversary_zenoh.py [--json]

A daemon runs in this process on a python-can virtual bus with the stand-in plant, its zenoh session
listening on tcp/127.0.0.1:<free port> with the shipped systemd/zenoh-robot.json5 (usrpwd + default-deny
ACL; a temporary credentials file). Sessions connect as mocap, operator, observer (monitor), and an
unlisted user, in client mode, scouting off. Every stream is bounded in count and time. The CLI probes
run amrctl / amrd run as subprocesses with timeouts. Prints the probe table (markdown) of
docs/reliability.md.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from amrd import payloads as pl  # noqa: E402
from amrd.bench.support import StandInPlant  # noqa: E402
from amrd.build.config import load_build  # noqa: E402
from amrd.io.zenoh.config import free_port, make_config  # noqa: E402
from amrd.runtime.daemon import Daemon  # noqa: E402
from amrd.io.links import make_daemon

USERS = {"amrd": "d-pw", "operator": "op-pw", "monitor": "mon-pw", "mocap": "moc-pw", "stranger": "str-pw"}
RATE_HZ = 100.0
ROWS: list[dict] = []


def row(probe, sent, expected, observed, ok):
    ROWS.append({"probe": probe, "sent": sent, "expected": expected, "observed": observed, "ok": bool(ok)})
    print(f"{'ok ' if ok else 'BAD'} {probe}: {observed}", file=sys.stderr, flush=True)


class Rig:
    def __init__(self, tmp: Path):
        users = tmp / "users.txt"
        users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
        self.port = free_port()
        conf = make_config(mode="peer", listen=[f"tcp/127.0.0.1:{self.port}"],
                           config_file=str(ROOT / "systemd" / "zenoh-robot.json5"),
                           extra={"transport/auth/usrpwd/dictionary_file": str(users),
                                  "transport/auth/usrpwd/password": USERS["amrd"]})
        b = load_build("paper-n8")
        self.build = b.with_changes(can={"interface": "virtual", "channel": f"adv-{os.getpid()}"},
                                    realtime={"selection_worker": "inline", "freeze_gc": False},
                                    safety={"feedback_timeout_s": 1.0, "heartbeat_timeout_s": 2.0})
        ch = self.build.can.channel
        self.dbus, self.pbus = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
        self.plant = StandInPlant(self.build, self.pbus)
        self.d = make_daemon(self.build, can_bus=self.dbus, zenoh_config=conf)
        self.d.open()
        self.plant.heartbeats()
        self.plant.start_thread()
        self.loop = threading.Thread(target=self.d.run, kwargs={"until": self.d.clock.now() + 600}, daemon=True)
        self.loop.start()
        self.s = {u: zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{self.port}"], user=u,
                                            password=USERS[u])) for u in ("mocap", "operator", "monitor", "stranger")}
        self.seq = 0
        self._good = threading.Event()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._mocap, daemon=True)
        self._t.start()
        time.sleep(0.5)

    def _mocap(self):
        while not self._stop.is_set():
            if self._good.is_set():
                self.seq += 1
                self.s["mocap"].put("amr/amr1/pose", pl.pose_payload(self.plant.w, self.seq, time.time()))
            time.sleep(1.0 / RATE_HZ)

    def query(self, user, verb, timeout=1.0):
        return [json.loads(r.ok.payload.to_bytes()) for r in self.s[user].get(f"amr/amr1/cmd/{verb}", timeout=timeout)
                if r.ok is not None]

    def running(self):
        """Good poses, then reset + trajectory + start as operator; True once RUNNING."""
        self._good.set()
        time.sleep(0.3)
        self.query("operator", "reset")
        self.s["operator"].get("amr/amr1/cmd/trajectory", payload=b'{"type":"line","speed":0.01}', timeout=1.0)
        self.query("operator", "start")
        end = time.monotonic() + 3.0
        while self.d.state != "RUNNING" and time.monotonic() < end:
            time.sleep(0.01)
        return self.d.state == "RUNNING"

    def stream(self, user, n, make):
        """n samples at RATE_HZ from `user`'s session; -> seconds from the first to STOPPED (None: never)."""
        self._good.clear()
        t0 = time.monotonic()
        t_stop = None
        for i in range(n):
            self.s[user].put("amr/amr1/pose", make(i))
            if t_stop is None and self.d.state != "RUNNING":
                t_stop = time.monotonic() - t0
            time.sleep(1.0 / RATE_HZ)
        time.sleep(0.1)
        if t_stop is None and self.d.state != "RUNNING":
            t_stop = time.monotonic() - t0
        return t_stop

    def close(self):
        self._stop.set()
        self._t.join(2)
        for s in self.s.values():
            s.close()
        self.d.request_shutdown()
        self.loop.join(10)
        self.d.close()
        self.plant.stop_thread()
        self.dbus.shutdown()
        self.pbus.shutdown()


def motion_probes(r: Rig):
    timeout = r.build.safety.pose_timeout_s
    skew = r.build.safety.pose_clock_skew_s
    c = r.d.counters
    n = 200
    cases = [
        ("replay: same seq, fresh stamps", lambda seq: (lambda i: pl.pose_payload(r.plant.w, seq, time.time())), "pose_seq_repeat"),
        ("replay: same seq, stamp 30 s old", lambda seq: (lambda i: pl.pose_payload(r.plant.w, seq, time.time() - 30.0)), "pose_stale_stamp"),
        ("advancing seq, stamps 30 s old", lambda seq: (lambda i: pl.pose_payload(r.plant.w, seq + 1 + i, time.time() - 30.0)), "pose_stale_stamp"),
        ("advancing seq, stamp 1.0 (1970)", lambda seq: (lambda i: pl.pose_payload(r.plant.w, seq + 1 + i, 1.0)), "pose_stale_stamp"),
        (f"advancing seq, stamps {skew + 1.0:g} s in the future", lambda seq: (lambda i: pl.pose_payload(r.plant.w, seq + 1 + i, time.time() + skew + 1.0)), "pose_future_stamp"),
    ]
    for name, mk, counter in cases:
        if not r.running():
            row(name, "-", "-", f"could not start: {r.d.state} {r.d.stop_reason}", False)
            continue
        before = c[counter]
        t_stop = r.stream("mocap", n, mk(r.seq))
        counted = c[counter] - before
        ok = t_stop is not None and t_stop <= timeout + 0.15 and counted >= n // 2 and "stale" in r.d.stop_reason
        row(name, f"{n} poses at {RATE_HZ:g} Hz (mocap user) to a RUNNING robot",
            f"not fresh: STOPPED (pose_stale) within pose_timeout_s {timeout} s; counted",
            f"STOPPED after {t_stop:.3f} s; {counted} counted as {counter}" if t_stop is not None else
            f"still {r.d.state}; {counted} counted", ok)
    p2c = r.d.stats["pose_to_can_us"]
    row("latency figure after the 1970/future stamps", "-", "pose_to_can_us only from checked stamps (< 1 s)",
        f"p99 {p2c['p99']:.0f} us, max {p2c['max']:.0f} us (n {p2c['n']})", p2c["max"] < 1e6)
    # spoofed poses from the observer and an unlisted user, to a RUNNING robot
    for user in ("monitor", "stranger", "operator"):
        if not r.running():
            row(f"{user}: fake pose 1 m away", "-", "-", "could not start", False)
            continue
        r._good.set()  # the real stream goes on; the fake one must not be delivered
        ok0 = r.d.net.counters()["pose_ok"]
        w_fake = [float(r.plant.w[0]) + 1.0, float(r.plant.w[1]), float(r.plant.w[2])]
        for i in range(n):
            r.s[user].put("amr/amr1/pose", pl.pose_payload(w_fake, 10**9 + i, time.time()))
            time.sleep(1.0 / RATE_HZ)
        delivered = r.d.net.counters()["pose_ok"] - ok0
        jumps = r.d.counters["guard_pose"]
        st = r.d.state
        ok = st == "RUNNING" and abs(float(r.d.w[0]) - float(r.plant.w[0])) < 0.05
        row(f"{user}: fake pose 1 m away", f"{n} poses at {RATE_HZ:g} Hz while the mocap streams",
            "not delivered (ACL): robot keeps RUNNING on the real poses",
            f"{st}; daemon's x - plant x = {float(r.d.w[0]) - float(r.plant.w[0]):+.4f} m; pose samples received "
            f"{delivered} (mocap's own ~{n}); pose guard trips {jumps}", ok)
    # commands from the observer / unlisted user
    r.query("operator", "stop")
    for user in ("monitor", "stranger", "mocap"):
        k = 50
        st0 = r.d.state
        replies = sum(len(r.query(user, "start", timeout=0.2)) for _ in range(k))
        row(f"{user}: cmd/start", f"{k} queries", "no reply, state unchanged",
            f"{replies} replies, state {st0} -> {r.d.state}", replies == 0 and r.d.state == st0)
    k = 20
    rep = sum(len(r.query("monitor", "status", timeout=1.0)) for _ in range(k))
    row("monitor: cmd/status", f"{k} queries", "answered (observers may read)", f"{rep} replies", rep == k)
    # a second daemon with the same robot name, reaching this one over zenoh
    refused = 0
    from amrd.runtime.ports import StartRefused

    tries = 3
    for _ in range(tries):
        ch = r.build.can.channel
        bus = can.Bus(interface="virtual", channel=ch)
        twin = make_daemon(r.build, can_bus=bus, zenoh_config=make_config(
            mode="peer", connect=[f"tcp/127.0.0.1:{r.port}"], user="amrd", password=USERS["amrd"]))
        try:
            twin.open()
        except StartRefused:
            refused += 1
        twin.close()
        bus.shutdown()
    row("second daemon, same robot name (in process)", f"{tries} starts", "each refused (StartRefused)",
        f"{refused}/{tries} refused", refused == tries)


def cli(args, env=None, timeout=60):
    e = dict(os.environ, PYTHONPATH=str(ROOT))
    e.pop("AMRCTL_PASSWORD", None)
    e.update(env or {})
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, env=e, cwd=ROOT)


def cli_probes(tmp: Path):
    amrctl = ["-c", "import sys; from amrd.ctl.main import main; sys.exit(main())", "--no-multicast-scouting", "--timeout", "0.5"]
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    bport = busy.getsockname()[1]
    fport = free_port()
    binf = tmp / "bin.jsonl"
    binf.write_bytes(bytes(range(256)) * 4)
    rec = tmp / "rec.jsonl"
    rec.write_text('{"key":"amr/amr1/state","rx":1,"payload":{}}\n')
    outfile = tmp / "figs"
    outfile.write_text("")
    bad5 = tmp / "bad.json5"
    bad5.write_text("{ mode: 'peer', bogus: 1 ")
    run = ["-m", "amrd.cli.main", "run", "--config", "paper-n8", "--can-interface", "virtual", "--can-channel", "adv-cli",
           "--max-seconds", "1"]
    cases = [
        ("amrctl -e 127.0.0.1:7447 status", amrctl + ["-e", "127.0.0.1:7447", "status"], 2),
        ("amrctl -l tcp/127.0.0.1:x status", amrctl + ["-l", "tcp/127.0.0.1:x", "status"], 2),
        ("amrctl -c missing.json5 status", amrctl + ["-c", str(tmp / "missing.json5"), "status"], 2),
        ("amrctl -c bad.json5 status", amrctl + ["-c", str(bad5), "status"], 2),
        ("amrctl -m peer -l <port in use> status", amrctl + ["-m", "peer", "-l", f"tcp/127.0.0.1:{bport}", "-e",
                                                              f"tcp/127.0.0.1:{fport}", "status"], 2),
        ("amrctl -e <nothing there> status", amrctl + ["-e", f"tcp/127.0.0.1:{fport}", "status"], 3),
        ("amrctl --user operator status (no password)", amrctl + ["--user", "operator", "status"], 2),
        ("amrctl --password x status (no user)", amrctl + ["--password", "x", "status"], 2),
        ("amrctl --user operator --password-file missing", amrctl + ["--user", "operator", "--password-file",
                                                                     str(tmp / "nope"), "status"], 2),
        ("amrctl plot <binary file>", amrctl + ["plot", str(binf), "--out", str(tmp / "o")], 1),
        ("amrctl plot --out <existing file>", amrctl + ["plot", str(rec), "--out", str(outfile)], 1),
        ("amrd run -l 127.0.0.1:7447", run + ["-l", "127.0.0.1:7447"], 2),
        ("amrd run -l <port in use>", run + ["-l", f"tcp/127.0.0.1:{bport}"], 1),
    ]
    for name, args, code in cases:
        p = cli(args)
        lines = [x for x in p.stderr.splitlines() if x.strip()]
        clean = not any(b in p.stderr for b in ("Traceback", "ZError", ".rs", "Json5Err"))
        ok = p.returncode == code and len(lines) == 1 and clean
        row(name, "1 run", f"exit {code}, one line naming the fix", f"exit {p.returncode}: {lines[0] if lines else ''}"
            if len(lines) <= 1 else f"exit {p.returncode}, {len(lines)} lines", ok)
    busy.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print the rows as JSON instead of a markdown table")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        r = Rig(tmp)
        try:
            motion_probes(r)
        finally:
            r.close()
        cli_probes(tmp)
    if a.json:
        print(json.dumps(ROWS, indent=1))
    else:
        print("| probe | sent | expected | observed | |\n|---|---|---|---|---|")
        for x in ROWS:
            obs = x["observed"].replace("|", "\\|")
            print(f"| {x['probe']} | {x['sent']} | {x['expected']} | {obs} | {'ok' if x['ok'] else 'FAIL'} |")
    bad = [x for x in ROWS if not x["ok"]]
    print(f"{len(ROWS) - len(bad)} passed, {len(bad)} failed", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
