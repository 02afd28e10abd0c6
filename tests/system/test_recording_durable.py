"""Recordings that survive a kill, a power cut and a full disk: `amrctl record` (JSON lines and MCAP) as a
process SIGKILLed mid-run, its file then cut at many random bytes, read back by the tolerant readers
(whole JSON lines; the `mcap` library's stream reader); a recording on a 64 kB tmpfs ends with one line.

Loopback only: the publisher is test_foxglove's FakeDaemon (zenoh on tcp/127.0.0.1, scouting off).
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap.stream_reader")
zenoh = pytest.importorskip("zenoh")

from amrd.ctl import foxglove_scene as fs  # noqa: E402
from amrd.ctl.recfile import RecordFile, read_jsonl, read_mcap  # noqa: E402
from amrd.ctl.recording import END_KEY, read_recording  # noqa: E402

from test_foxglove import FakeDaemon  # noqa: E402  (the loopback publisher of telemetry and events)

ROOT = Path(__file__).resolve().parents[2]
HZ = 50.0
RECORD_S = 3.0  # the recorder runs this long before the kill
CUTS = 200  # random truncation points per file


@pytest.fixture
def fake():
    d = FakeDaemon()
    yield d
    d.close()


def record_then_kill(fake, path: Path, fmt: str) -> float:
    """`amrctl record` in a process of its own, SIGKILLed after RECORD_S of telemetry; -> the kill's
    publication index (how many telemetry documents had been published)."""
    fake.publish(duration=RECORD_S + 20.0, hz=HZ)
    code = "import sys; from amrd.ctl.main import main; sys.exit(main(sys.argv[1:]))"
    p = subprocess.Popen([sys.executable, "-c", code, *fake.args, "record", str(path), "--format", fmt],
                         cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 60 and (not path.exists() or path.stat().st_size < 20_000):
            time.sleep(0.05)  # the process has started and telemetry flows (the config record alone is ~5 kB)
        time.sleep(RECORD_S)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    fake.stop.set()
    assert p.returncode == -signal.SIGKILL
    return time.monotonic() - t0


def _complete_tail(data: bytes) -> int:
    """1 when the bytes after the last newline are a whole JSON object (a cut just before its newline), else 0."""
    tail = data[data.rfind(b"\n") + 1:]
    try:
        return int(bool(tail.strip()) and isinstance(json.loads(tail), dict))
    except ValueError:
        return 0


def states(docs):
    return [d["payload"]["seq"] for d in docs if d.get("key") == "amr/amr1/state" and "payload" in d]


def test_record_jsonl_sigkill_keeps_every_whole_line_and_cuts_read_as_whole_lines(fake, tmp_path):
    path = tmp_path / "run.jsonl"
    record_then_kill(fake, path, "jsonl")
    data = path.read_bytes()
    docs, bad = read_jsonl(data.decode("utf-8"))
    seqs = states(docs)
    assert bad == 0 and data.endswith(b"\n")  # a kill loses no byte written: every line is whole
    assert len(seqs) >= RECORD_S * HZ * 0.3 and seqs == sorted(seqs)  # the publisher's rate on a loaded host
    assert docs[0]["key"] == "amr/amr1/config"
    rng = random.Random(24)
    cut = tmp_path / "cut.jsonl"
    for _ in range(CUTS):  # a power cut: the file ends at any byte
        k = rng.randrange(len(data) + 1)
        cut.write_bytes(data[:k])
        got = read_recording(str(cut))
        whole = data[:k].count(b"\n") + _complete_tail(data[:k])
        assert len(got) == whole  # every whole line, the torn one skipped
        assert states(got) == seqs[:len(states(got))]


def mcap_states(msgs):
    return [json.loads(m[2])["seq"] for m in msgs if m[0] == fs.TOPIC_TELEMETRY]


def test_record_mcap_sigkill_keeps_all_but_the_last_second_and_cuts_read_with_the_stream_reader(fake, tmp_path):
    path = tmp_path / "run.mcap"
    record_then_kill(fake, path, "mcap")
    rec = read_mcap(str(path))
    msgs, why = rec.messages, rec.why
    seqs = mcap_states(msgs)
    assert why is not None  # no summary: the file of a killed recorder ends in an unfinished chunk
    assert seqs and seqs == sorted(seqs)
    # the chunks are closed at least once a second: all but at most ~1 s (+ the flush period) of telemetry
    received = max(seqs) - min(seqs) + 1
    assert received >= (RECORD_S - 1.5) * HZ, (received, why)
    data = path.read_bytes()
    rng = random.Random(24)
    cut = tmp_path / "cut.mcap"
    sizes = sorted(rng.randrange(len(data) + 1) for _ in range(CUTS))
    prev = 0
    for k in sizes:
        cut.write_bytes(data[:k])
        got = read_mcap(str(cut)).messages  # never raises: it reads up to the first record that is not whole
        s = mcap_states(got)
        assert s == seqs[:len(s)] and len(s) >= prev  # a longer cut never reads less
        prev = len(s)


@pytest.fixture
def tiny_fs(tmp_path):
    """A 64 kB tmpfs (root only): a disk that fills within a second of telemetry."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {r.stderr.decode().strip()[:120]}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


@pytest.mark.parametrize("fmt", ["jsonl", "mcap"])
def test_record_on_a_disk_full_from_the_start_is_one_line(fake, tiny_fs, fmt):
    (tiny_fs / "fill").write_bytes(b"\0" * 60_000)
    try:
        (tiny_fs / "fill2").write_bytes(b"\0" * 60_000)
    except OSError:
        pass  # full
    fake.publish(duration=30.0, hz=200.0)
    code = "import sys; from amrd.ctl.main import main; sys.exit(main(sys.argv[1:]))"
    p = subprocess.run([sys.executable, "-c", code, *fake.args, "record", str(tiny_fs / f"r.{fmt}"), "--format", fmt,
                        "--duration", "10"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 1 and len(lines) == 1 and "disk full" in lines[0], p.stderr


@pytest.mark.parametrize("fmt", ["jsonl", "mcap"])
def test_record_on_a_full_disk_ends_with_one_line_and_a_readable_file(fake, tiny_fs, fmt):
    """`amrctl record` as a process (its whole stderr: the Foxglove SDK's own log lines would show there)."""
    path = tiny_fs / f"run.{fmt}"
    fake.publish(duration=30.0, hz=200.0)
    t0 = time.monotonic()
    code = "import sys; from amrd.ctl.main import main; sys.exit(main(sys.argv[1:]))"
    p = subprocess.run([sys.executable, "-c", code, *fake.args, "record", str(path), "--format", fmt,
                        "--duration", "25"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    rc, err = p.returncode, p.stderr
    assert time.monotonic() - t0 < 22  # ended by the full disk, not by the duration
    lines = err.strip().splitlines()
    assert rc == 1 and len(lines) == 1 and "disk full" in lines[0] and str(path) in lines[0], err
    if fmt == "jsonl":
        docs, bad = read_jsonl(path.read_text(encoding="utf-8"))
        assert bad == 0 and states(docs)  # the torn line was cut off
        if docs[-1]["key"] == END_KEY:  # the end record, when it still fitted
            assert docs[-1]["payload"]["kind"] == "recording_ended"
    else:
        msgs = read_mcap(str(path)).messages
        assert mcap_states(msgs)


def test_record_file_after_a_failed_write_drops_and_counts(tmp_path, monkeypatch):
    """The first failed write ends the file: later writes are refused, the reason is one line."""
    import errno

    f = RecordFile(str(tmp_path / "x.bin"))
    f.write(b"abc")
    real = os.write

    def full(fd, data):
        if fd == f.fd:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)

    monkeypatch.setattr(os, "write", full)
    with pytest.raises(OSError):
        f.write(b"def")
    monkeypatch.setattr(os, "write", real)
    with pytest.raises(OSError):
        f.write(b"ghi")
    f.close()
    assert f.error == "disk full (No space left on device)" and f.dropped == 1 and f.written == 3
    assert (tmp_path / "x.bin").read_bytes() == b"abc"


def test_hil_report_mcap_sigkilled_mid_run_reads_up_to_the_last_second(tmp_path):
    """`amr-hil run --report DIR` (lock-step) SIGKILLed while it writes DIR/paper_smooth.mcap."""
    out = tmp_path / "report"
    code = "import sys; from hil.cli import main; sys.exit(main(sys.argv[1:]))"
    p = subprocess.Popen([sys.executable, "-c", code, "run", "--scenario", "paper", "--clock", "lockstep",
                          "--report", str(out)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    path = out / "paper_smooth.mcap"
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120 and (not path.exists() or path.stat().st_size < 200_000):
            time.sleep(0.05)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    assert p.returncode == -signal.SIGKILL, "the run ended before the kill: give it a longer scenario"
    size = path.stat().st_size
    rec = read_mcap(str(path))
    msgs, why = rec.messages, rec.why
    seqs = mcap_states(msgs)
    assert why is not None and len(seqs) > 100 and seqs == sorted(seqs)
    assert not (out / "paper_smooth_metrics.json").exists()  # the metrics come at the end, atomically
    assert size > 200_000
