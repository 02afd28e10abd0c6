"""`amrd run` as the service runs it, under the journal: a fresh process of the console script writes
syslog priority lines on $JOURNAL_STREAM, or native journal entries with AMRD_* fields when journald's
socket is there (the log lines themselves: tests/unit/amrd/test_journal.py)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from amrd.io.zenoh.config import free_port


def test_amrd_run_under_journal_stream_and_version(tmp_path):
    exe = Path(sys.executable).parent / "amrd"
    if not exe.exists():
        pytest.skip("the amrd console script is not installed in this environment")
    r = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("amrd ") and "CAN protocol" in r.stdout
    err = tmp_path / "stderr"
    with open(err, "w") as f:
        st = os.fstat(f.fileno())
        env = dict(os.environ, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}",
                   AMRD_JOURNAL_SOCKET=str(tmp_path / "no-journald"))  # no native socket: priority lines
        p = subprocess.run([str(exe), "run", "--config", "paper-n8", "--can-interface", "virtual", "--can-channel",
                            f"journal-{os.getpid()}", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
                            "--max-seconds", "1", "--log-level", "debug"], stderr=f, stdout=subprocess.PIPE,
                           env=env, timeout=90)
    lines = err.read_text().splitlines()
    assert p.returncode == 0, lines
    assert lines and all(ln[:1] == "<" and ln[2] == ">" for ln in lines), lines
    assert any(ln.startswith("<5>amrd ") for ln in lines)
    assert any("stopped in IDLE" in ln for ln in lines)


def test_amrd_run_sends_native_entries_with_fields(tmp_path):
    """Under the journal with journald's socket there (bound here): every line is an entry with AMRD_* fields."""
    import socket

    exe = Path(sys.executable).parent / "amrd"
    if not exe.exists():
        pytest.skip("the amrd console script is not installed in this environment")
    path = tmp_path / "journal.socket"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(0.5)
    err = tmp_path / "stderr"
    try:
        with open(err, "w") as f:
            st = os.fstat(f.fileno())
            env = dict(os.environ, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}", AMRD_JOURNAL_SOCKET=str(path))
            p = subprocess.run([str(exe), "run", "--config", "paper-n8", "--can-interface", "virtual",
                                "--can-channel", f"journal-n-{os.getpid()}", "--zenoh-listen",
                                f"tcp/127.0.0.1:{free_port()}", "--max-seconds", "1", "--log-level", "debug"],
                               stderr=f, stdout=subprocess.PIPE, env=env, timeout=90)
        got = []
        for _ in range(1000):  # bounded: the daemon has exited, the socket holds what it sent
            try:
                got.append(sock.recv(65536))
            except socket.timeout:
                break
    finally:
        sock.close()
    assert p.returncode == 0, err.read_text()
    fields = []
    for d in got:
        entry = {}
        for line in d.split(b"\n"):
            if b"=" in line:
                k, v = line.split(b"=", 1)
                entry[k.decode()] = v.decode()
        fields.append(entry)
    assert any(e.get("MESSAGE", "").startswith("amrd ") and e.get("PRIORITY") == "5" for e in fields), fields
    assert all(e.get("SYSLOG_IDENTIFIER") == "amrd" for e in fields)
    kinds = {e.get("AMRD_KIND") for e in fields}
    assert kinds - {None}, fields  # the daemon's events carry their kind
    assert "Traceback" not in err.read_text()
