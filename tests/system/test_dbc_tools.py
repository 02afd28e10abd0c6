"""The DBC files through cantools' own command line, as a user runs it: `cantools dump` of amr.dbc and
amr_fd.dbc is clean, `cantools decode` reads candump logs of every frame kind (the DBC itself:
tests/unit/firmware_protocol/test_protocol_dbc.py, test_protocol_fd.py)."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

import firmware_protocol as fp

pytestmark = pytest.mark.no_deadline  # cantools' command line computes and exits

PKG = Path(fp.__file__).resolve().parent
DBC = PKG / "amr.dbc"


def run_cantools(*args, stdin=None):
    return subprocess.run([sys.executable, "-m", "cantools", *args], input=stdin,
                          capture_output=True, text=True, timeout=120, check=False)


def run_cantools(*args, stdin=None):
    return subprocess.run([sys.executable, "-m", "cantools", *args], input=stdin,
                          capture_output=True, text=True, timeout=120, check=False)


def test_cantools_dump_is_clean():
    r = run_cantools("dump", str(DBC))
    assert r.returncode == 0 and r.stderr == ""
    assert "Command_8" in r.stdout and "Heartbeat_15" in r.stdout


def test_candump_log_decodes_with_cantools_cli():
    frames = _frames()
    default = "".join(f"  vcan0  {arb:03X}   [{len(d)}]  {' '.join(f'{b:02X}' for b in d)}\n"
                      for arb, d in frames)
    logfmt = "".join(f"({1700000000 + i * 0.01:.6f}) vcan0 {arb:03X}#{d.hex().upper()}\n"
                     for i, (arb, d) in enumerate(frames))
    for text in (default, logfmt):
        r = run_cantools("decode", "--single-line", str(DBC), stdin=text)
        assert r.returncode == 0 and r.stderr == "", r.stderr
        out = r.stdout
        assert "Unknown frame" not in out
        lines = [ln for ln in out.splitlines() if ln.strip()]
        assert len(lines) == len(frames)
        assert "Sync(Tick: 1)" in out
        assert re.search(r"Command_3\(YawRate: 0\.5 rad/s, WheelRate0: 1\.5 rad/s, "
                         r"WheelRate1: -2\.0 rad/s, Enable: ENABLED, Lift: LIFT, Counter: 7\)", out)
        assert "Heartbeat_3(State: OPERATIONAL" in out
        assert "Feedback_3(Yaw: 0.25 rad" in out and "Pitch: LIFTING" in out
        assert "WheelFeedback_3(" in out and "EStop(Active: ASSERTED)" in out
        assert "Reset_All(Action: CLEAR_FAULTS)" in out


def test_cantools_dump_of_fd_dbc_is_clean():
    r = subprocess.run([sys.executable, "-m", "cantools", "dump", str(PKG / "amr_fd.dbc")], capture_output=True,
                       text=True, timeout=120, check=False)
    assert r.returncode == 0 and r.stderr == "" and "SyncCommand" in r.stdout and "Heartbeat_16" in r.stdout


def _frames():
    node = fp.NodeStateMachine(3, 2)
    frames = [fp.encode(fp.Sync(1))]
    frames += node.handle(*frames[0])
    frames.append(fp.encode(fp.Command(3, 0.5, (1.5, -2.0), True, True, 7)))
    node.handle(*frames[-1])
    frames.append(fp.encode(fp.Sync(2)))
    frames += node.handle(*frames[-1])
    frames += node.feedback_frames(0.25, -0.5, (1.0, 2.0), (3.0, -4.0), fp.PitchState.LIFTING)
    frames += [fp.encode(fp.EStop(True)), fp.encode(fp.Reset(0))]
    return frames
