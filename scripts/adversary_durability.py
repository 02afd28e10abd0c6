"""The durability adversary: recorders killed and cut by a power loss, a full disk, files killed while they
are written, a mocap clock off by seconds, the daemon's wall clock stepped by an hour, the selection worker
killed / stopped / answering garbage. Prints one markdown table row per probe (what was injected and how,
expected, observed) — the table of docs/reliability.md, "Durability"; exit 1 if a probe is not as expected.

    PYTHONPATH=. python scripts/adversary_durability.py [--json]

Loopback only: the telemetry publisher is a zenoh peer on tcp/127.0.0.1 with scouting off; `amrctl record`
runs as a process of its own; the daemon probes run the lock-step daemon with the stand-in plant of the
tests (python-can's virtual bus, no network). The full-disk probe mounts a 64 kB tmpfs (root only;
otherwise the row says it was not run). Every loop is bounded in count and time.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from amrd import payloads  # noqa: E402
from amrd.build.config import as_dict, load_build  # noqa: E402
from amrd.ctl import foxglove_scene as fs  # noqa: E402
from amrd.ctl.recfile import read_jsonl, read_mcap  # noqa: E402
from amrd.io.zenoh.config import free_port, loopback  # noqa: E402

ROWS: list[dict] = []
BUILD = load_build("paper-n8")


def row(probe, injected, expected, observed, ok):
    ROWS.append({"probe": probe, "injected": injected, "expected": expected, "observed": observed, "pass": bool(ok)})


class Publisher:
    """A zenoh peer on loopback answering cmd/config and publishing telemetry at `hz` (bounded)."""

    def __init__(self):
        import zenoh

        self.port = free_port()
        self.session = zenoh.open(loopback(self.port, listen=True))
        self.queryable = self.session.declare_queryable("amr/amr1/cmd/*", self._on_query)
        self.stop = threading.Event()
        self.thread = None

    def _on_query(self, q):
        q.reply(q.key_expr, payloads.reply_ok(as_dict(BUILD)))

    @property
    def args(self):
        return ["-e", f"tcp/127.0.0.1:{self.port}", "--no-multicast-scouting", "--timeout", "1"]

    def publish(self, seconds: float, hz: float):
        from test_foxglove import telemetry  # the documents of the Foxglove tests (every field drawn)

        def run():
            for i in range(int(seconds * hz)):
                if self.stop.is_set():
                    return
                self.session.put("amr/amr1/state", payloads.dumps(telemetry(i)))
                self.stop.wait(1.0 / hz)

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def close(self):
        self.stop.set()
        if self.thread:
            self.thread.join(timeout=5)
        self.queryable.undeclare()
        self.session.close()


CTL = "import sys; from amrd.ctl.main import main; sys.exit(main(sys.argv[1:]))"


def kill_recorder(tmp: Path, fmt: str, record_s: float = 3.0) -> tuple[Path, float]:
    pub = Publisher()
    path = tmp / f"killed.{fmt}"
    try:
        pub.publish(record_s + 30.0, 50.0)
        p = subprocess.Popen([sys.executable, "-c", CTL, *pub.args, "record", str(path), "--format", fmt],
                             cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        end = time.monotonic() + 60
        while time.monotonic() < end and (not path.exists() or path.stat().st_size < 1000):
            time.sleep(0.05)
        t0 = time.monotonic()
        time.sleep(record_s)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        return path, time.monotonic() - t0
    finally:
        pub.close()


def seqs_jsonl(docs):
    return [d["payload"]["seq"] for d in docs if d.get("key") == "amr/amr1/state" and "payload" in d]


def seqs_mcap(msgs):
    return [json.loads(m[2])["seq"] for m in msgs if m[0] == fs.TOPIC_TELEMETRY]


def probe_recorders(tmp: Path, cuts: int = 200) -> None:
    rng = random.Random(24)
    path, _ = kill_recorder(tmp, "jsonl")
    data = path.read_bytes()
    docs, bad = read_jsonl(data.decode("utf-8"))
    s = seqs_jsonl(docs)
    whole = data.endswith(b"\n")
    row("amrctl record (JSON lines) SIGKILLed", "`amrctl record F` as a process, `kill -9` after 3 s of 50 Hz telemetry",
        "every line whole", f"{len(s)} telemetry lines, {bad} torn, file ends with a newline: {whole}",
        bad == 0 and whole and len(s) >= 75)
    worst = 0
    for _ in range(cuts):
        k = rng.randrange(len(data) + 1)
        got, bad_k = read_jsonl(data[:k].decode("utf-8", "ignore"))
        worst = max(worst, data[:k].count(b"\n") - len(got))
    row("JSON lines cut at a random byte", f"the killed file truncated at {cuts} random offsets (a power cut)",
        "every whole line read, the torn one skipped", f"{cuts} cuts, lines lost beyond the torn one: {worst}", worst == 0)

    path, _ = kill_recorder(tmp, "mcap")
    rec = read_mcap(str(path))
    msgs, why = rec.messages, rec.why
    s = seqs_mcap(msgs)
    span = (max(s) - min(s) + 1) / 50.0 if s else 0.0
    row("amrctl record --format mcap SIGKILLed", "`amrctl record F --format mcap`, `kill -9` after 3 s",
        "the stream reader reads all but at most ~1 s", f"{len(s)} telemetry messages = {span:.2f} s of 3 s; "
        f"tail: {(why or 'none')[:60]}", span >= 1.5 and s == sorted(s))
    data = path.read_bytes()
    prev, mono, raised = 0, True, 0
    for k in sorted(rng.randrange(len(data) + 1) for _ in range(cuts)):
        cut = tmp / "cut.mcap"
        cut.write_bytes(data[:k])
        try:
            got = read_mcap(str(cut)).messages
        except Exception:
            raised += 1
            continue
        n = len(seqs_mcap(got))
        mono &= n >= prev
        prev = n
    row("MCAP cut at a random byte", f"the killed file truncated at {cuts} random offsets",
        "read up to the first torn record, never an error", f"{cuts} cuts, reader errors {raised}, "
        f"longer cut never reads less: {mono}", raised == 0 and mono)


def probe_full_disk(tmp: Path) -> None:
    for fmt in ("jsonl", "mcap"):
        for full_at_start in (False, True):
            mnt = tmp / f"full-{fmt}-{int(full_at_start)}"
            mnt.mkdir()
            r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True)
            if r.returncode != 0:
                row("amrctl record on a full disk", "64 kB tmpfs", "exit 1, one line",
                    "not run: cannot mount a tmpfs (needs root)", True)
                return
            pub = Publisher()
            try:
                if full_at_start:
                    subprocess.run(["dd", "if=/dev/zero", f"of={mnt / 'fill'}", "bs=1k", "count=100"], capture_output=True)
                pub.publish(20.0, 200.0)
                t0 = time.monotonic()
                p = subprocess.run([sys.executable, "-c", CTL, *pub.args, "record", str(mnt / f"r.{fmt}"), "--format",
                                    fmt, "--duration", "15"], cwd=ROOT, capture_output=True, text=True, timeout=60)
                lines = p.stderr.strip().splitlines()
                row(f"amrctl record ({fmt}) on a {'full' if full_at_start else 'filling'} disk",
                    f"`mount -t tmpfs -o size=64k`{', filled by dd first' if full_at_start else ''}, 200 Hz telemetry",
                    "exit 1 within seconds, one line naming the file and 'disk full'",
                    f"exit {p.returncode} after {time.monotonic() - t0:.1f} s, {len(lines)} line: "
                    f"{lines[-1][:100] if lines else ''}",
                    p.returncode == 1 and len(lines) == 1 and "disk full" in lines[0])
            finally:
                pub.close()
                subprocess.run(["umount", str(mnt)], capture_output=True)


WRITER = """
import json, sys
from amrd.atomicfile import write_atomic
print("ready", flush=True)
n = 0
while True:
    n += 1
    write_atomic(sys.argv[1], json.dumps({"n": n, "fill": [n] * 40000}))
"""


def probe_atomic(tmp: Path, kills: int = 40) -> None:
    from amrd.atomicfile import write_atomic

    path = tmp / "metrics.json"
    write_atomic(path, json.dumps({"n": 0, "fill": [0] * 40000}))
    rng, torn, ns = random.Random(24), 0, []
    for _ in range(kills):
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], cwd=ROOT, stdout=subprocess.PIPE)
        p.stdout.readline()
        time.sleep(rng.uniform(0.0, 0.15))
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        p.stdout.close()
        try:
            d = json.loads(path.read_text())
            ok = d["fill"] == [d["n"]] * 40000
            ns.append(d["n"])
        except (ValueError, KeyError):
            ok = False
        torn += not ok
    row("a file rewritten through write_atomic, SIGKILLed", f"a child rewriting a 200 kB JSON in a loop, `kill -9` at "
        f"{kills} random instants", "old or new content, whole", f"{torn} torn of {kills}; versions seen up to {max(ns or [0])}",
        torn == 0 and max(ns or [0]) > 0)


def lockstep(offset=0.0, wall_step=None, worker="inline"):
    from amrd.testing.lockstep import LockStep, standin_build as test_build

    class Wall:
        def __init__(self, w):
            self.w, self.step, self.virtual = w, 0.0, True

        def now(self):
            return self.w.now() + self.step

    b = test_build(worker=worker, realtime={"selection_wait": False}) if worker != "inline" else test_build()
    h = LockStep(b, daemon_wall=Wall)
    h.stamp_offset = offset
    h.step(10)
    h.cmd("trajectory", {"type": "line", "speed": 0.02})
    h.apply("start")
    h.step(5)
    return h


def probe_clocks() -> None:
    for off in (2.0, -2.0):
        h = lockstep(off)
        try:
            h.step(300)
            refused = sum(v for k, v in h.d.counters.items() if k.startswith("pose_") and k != "pose_seq_reset")
            pc = h.d.last_telemetry["pose_clock"]
            row(f"mocap clock {off:+g} s", f"stamps = capture time {off:+g} s (lock-step daemon; HIL: "
                f"`mocap.clock_offset_s: {off:g}`)", "RUNNING, no pose refused, the offset estimated",
                f"{h.d.state}, refused {refused}, offset_s {pc['offset_s']:+.3f}, spread_s {pc['spread_s']:.3f}",
                h.d.state == "RUNNING" and refused == 0 and abs(pc["offset_s"] + off) < 1e-3)
            h.pose_paused = True
            for _ in range(25):
                h.publish_pose(stamp=h.wall.now() + off - 1.0)
                h.step()
            row(f"replayed poses, mocap {off:+g} s", "advancing seq, stamps 1 s older than the stream's, while RUNNING",
                "refused, STOPPED on the pose timeout", f"{h.d.state} ({h.d.stop_reason[:50]}), stale stamps "
                f"{h.d.counters['pose_stale_stamp']}", h.d.state == "STOPPED" and h.d.counters["pose_stale_stamp"] >= 20)
        finally:
            h.close()
    for step in (3600.0, -3600.0):
        rows = []
        for stepped in (False, True):
            h = lockstep()
            try:
                out = []
                for k in range(300):
                    if stepped and k == 150:
                        h.daemon_wall.step = step
                    h.step()
                    t = h.d.last_telemetry
                    out.append((h.d.state, h.d.pose_seq, round(h.d.status()["pose_age_s"], 9), t["t"], t["timing"]["ticks"]))
                rows.append(out)
            finally:
                h.close()
        same = rows[0] == rows[1]
        row(f"daemon wall clock {step:+.0f} s mid-run", "the daemon's injected wall clock stepped at tick 150 of 300 "
            "(as `date -s` / an NTP step)", "nothing changes: states, pose ages, t, ticks tick by tick",
            f"identical to the run without the step: {same}; {rows[1][-1][0]}", same and rows[1][-1][0] == "RUNNING")


def probe_selector() -> None:
    from amrd.model.modes import mode_table
    from amrd.runtime.selector import SelResult, Selector
    from amrd.runtime.selwire import pack_result, record_kind
    from amrd.testing.lockstep import events_within
    from test_runtime_selector import pred

    b = load_build("paper-n8").with_changes(realtime={"selection_worker": "process"})
    for fault in ("SIGKILL", "SIGSTOP", "garbage"):
        s = Selector(b, mode_table(b), b.controller, "process")
        s.start()
        pid = s.worker_pid
        try:
            s.submit(1, pred(b), np.zeros(b.n, dtype=bool))
            if fault == "garbage":
                s._kill_proc()
                a, c = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
                s._conn, peer = Connection(a.detach()), Connection(c.detach())
                s.submit(2, pred(b), np.zeros(b.n, dtype=bool))
                for _ in range(2):  # the trajectory (a new connection), then the request
                    if peer.poll(5.0) and record_kind(peer.recv_bytes()) == "request":
                        break
                peer.send_bytes(pack_result(SelResult(2, 999, np.zeros(b.n, dtype=bool), False, "", 1.0, {})))
            else:
                s.take(1, wait=30.0)
                os.kill(pid, getattr(signal, fault))
                s.submit(2, pred(b), np.zeros(b.n, dtype=bool))
            t0, r = time.monotonic(), None
            while r is None and time.monotonic() - t0 < 10.0:
                r = s.take(2, wait=0.05) if s.lost else (s.peek(2) and None)
                time.sleep(0.05)
            t_lost = time.monotonic() - t0
            seq, end = 3, time.monotonic() + 90.0
            while s.restarts == 0 and time.monotonic() < end:
                s.submit(seq, pred(b), np.zeros(b.n, dtype=bool))
                s.take(seq)
                seq, _ = seq + 1, time.sleep(0.1)
            ev = events_within(s)  # the loss's line, from its reaper thread
            grounded = r is not None and r.index == 0 and r.fallback
            row(f"selection worker {fault}", {"SIGKILL": "`kill -9 <worker pid>` with a request pending",
                                              "SIGSTOP": "`kill -STOP <worker pid>` with a request pending",
                                              "garbage": "the worker answers mode 999 (a socket in its place)"}[fault],
                "pending request answered all grounded, worker restarted with back-off, one line",
                f"grounded {grounded} after {t_lost:.1f} s; restarted {s.restarts} ({time.monotonic() - t0:.1f} s); "
                f"line: {ev[0][0][:70] if ev else '-'}", grounded and s.restarts == 1 and len(ev) == 1)
        finally:
            try:
                os.kill(pid, signal.SIGCONT)
            except (ProcessLookupError, TypeError):
                pass
            s.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="amrd-durability-") as d:
        tmp = Path(d)
        for probe in (probe_recorders, probe_full_disk, probe_atomic):
            probe(tmp)
        probe_clocks()
        probe_selector()
    if a.json:
        print(json.dumps(ROWS, indent=1))
    else:
        print("| probe | injected (how) | expected | observed | pass |")
        print("|---|---|---|---|---|")
        for r in ROWS:
            print(f"| {r['probe']} | {r['injected']} | {r['expected']} | {r['observed']} | {'yes' if r['pass'] else 'NO'} |")
        ok = sum(r["pass"] for r in ROWS)
        print(f"\n{len(ROWS)} probes, {ok} as expected, {time.monotonic() - t0:.1f} s")
    return 0 if all(r["pass"] for r in ROWS) else 1


if __name__ == "__main__":
    sys.exit(main())
