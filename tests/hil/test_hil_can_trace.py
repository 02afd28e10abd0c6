"""`amr-hil run --can-trace FILE`: every frame the daemon sends and receives, in a candump log that cantools decodes
with the protocol's DBC, its channel named as in the build (not the HIL's in-process virtual channel)."""
import re
import subprocess
import sys

import pytest

pytest.importorskip("pymunk")

import firmware_protocol as fp
from firmware_protocol import codec_fd
from hil.cli import main

pytestmark = pytest.mark.hil

LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3})#([0-9A-F]*) ([TR])$")


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_run_can_trace_is_a_candump_log_cantools_decodes(tmp_path, capsys, fd):
    path = tmp_path / "trace.log"
    assert main(["run", "--duration", "0.3", "--json", "--can-trace", str(path)] + (["--can-fd"] if fd else [])) == 0
    capsys.readouterr()
    lines = path.read_text().splitlines()
    parsed = [LINE.match(ln) for ln in lines if "##" not in ln]  # candump writes FD frames as id##flags+data
    fd_lines = [ln for ln in lines if "##" in ln]
    assert lines and (fd_lines if fd else not fd_lines)
    chans = {ln.split()[1] for ln in lines}
    assert chans == {"can0"}  # the build's channel, the same in every run
    dirs = {ln.rsplit(" ", 1)[1] for ln in lines}
    assert dirs == {"T", "R"}
    proto = codec_fd if fd else fp.codec
    ids = {int(ln.split()[2].split("#")[0], 16) for ln in lines}
    assert proto.SYNC_ID in ids and proto.frame_id("Feedback", 1) in ids and proto.frame_id("Heartbeat", 1) in ids
    assert all(m is not None for m in parsed)
    dbc = str(proto.dbc_path())
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", dbc], input=path.read_text(), text=True,
                         capture_output=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "Feedback_1(" in out.stdout and "Heartbeat_1(" in out.stdout
    assert ("SyncCommand(" if fd else "Sync(") in out.stdout
    unknown = [ln for ln in out.stdout.splitlines() if "Unknown" in ln]
    assert not unknown, unknown[:3]
