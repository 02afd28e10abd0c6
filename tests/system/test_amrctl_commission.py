"""`amrctl commission` in real time against the HIL's virtual nodes + plant (a thread, python-can's virtual bus,
the pose stream over zenoh on tcp/127.0.0.1): it names the miswiring, writes the calibrated build as a new file
(never over one, never the operator's), refuses to move with another master on the bus or without a fresh pose,
stops and grounds on Ctrl-C, and every user error is one line."""
import io
import os
import signal
import threading
import time
import uuid

import can
import pytest

pytest.importorskip("pymunk")

import firmware_protocol as fp
from amrd.build.config import load_build
from amrd.ctl.main import main
from amrd.ctl.commission import RealtimeWait
from amrd.io.zenoh.config import free_port
from hil.world import miswire
from hil.studies.commission import RealtimeRobot

pytestmark = pytest.mark.slow

B = load_build("paper-n8")
SPEC = "swap:2/3,invert:4,offset:5/0.05,wheel:6"


def channel() -> str:
    return f"amrctl-commission-{uuid.uuid4().hex[:10]}"


def ctl(*argv, connect=None):
    out, err = io.StringIO(), io.StringIO()
    pre = ["-e", connect, "--no-multicast-scouting", "--timeout", "1"] if connect else []
    rc = main([*pre, *argv], out=out, err=err)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture
def build_file(tmp_path):
    """The operator's build file (a copy of paper-n8, comments and all)."""
    from importlib import resources

    p = tmp_path / "robot.yaml"
    p.write_text((resources.files("amrd.build") / "builds" / "paper-n8.yaml").read_text())
    return p


class Listener:
    """A second node on the bus that records every host frame (Commands, Syncs) it sees."""

    def __init__(self, ch):
        self.bus = can.Bus(interface="virtual", channel=ch)

    def host_frames(self):
        got = []
        for _ in range(100_000):
            m = self.bus.recv(timeout=0.0)
            if m is None:
                break
            try:
                msg = fp.from_can_message(m)
            except Exception:
                continue
            if isinstance(msg, (fp.Command, fp.Sync)):
                got.append(msg)
        self.bus.shutdown()
        return got


def test_commission_realtime_names_each_miswiring_and_writes_a_new_calibrated_file(build_file, tmp_path):
    ch, ep = channel(), f"tcp/127.0.0.1:{free_port()}"
    before = build_file.read_bytes()
    out_file = tmp_path / "robot-calibrated.yaml"
    with RealtimeRobot(B, miswire.parse(SPEC, B.n), ch, pose_endpoint=ep, max_s=90) as robot:
        t0 = time.monotonic()
        rc, out, err = ctl("commission", "--build", str(build_file), "--can-interface", "virtual", "--can-channel", ch,
                           "--pose", "--out", str(out_file), connect=ep)
        wall = time.monotonic() - t0
        final = robot.final()
    assert rc == 0, err
    assert wall < 60
    for text in ("[swapped_ids] segment 2: driven by node 3", "[swapped_ids] segment 3: driven by node 2",
                 "[yaw_encoder_sign] segment 4", "[yaw_offset] segment 5: yaw zero offset +0.05",
                 "[wheel_direction] segment 6"):
        assert text in out, out
    assert "[pitch_time]" not in out and "[yaw_gain]" not in out  # no false findings from real-time jitter
    assert build_file.read_bytes() == before  # the operator's file is never edited
    cal = load_build(out_file).raw["calibration"]
    assert cal["verified"] and cal["node_ids"] == [1, 3, 2, 4, 5, 6, 7, 8]
    assert cal["yaw_sign"][3] == -1 and cal["wheel_sign"][5] == -1 and abs(cal["yaw_offset_rad"][4] - 0.05) < 0.01
    # the diff adds the calibration section and keeps every line of the operator's file (comments too)
    diff = out[out.index("--- " + str(build_file)):]
    assert "+calibration:" in diff
    assert not [ln for ln in diff.splitlines()[2:] if ln.startswith("-")]
    assert set(final["node_states"]) == {"PRE_OPERATIONAL"} and not any(final["lifted"])


def test_commission_without_pose_marks_the_unchecked_mapping_unverified(tmp_path):
    ch = channel()
    out_file = tmp_path / "cal.yaml"
    with RealtimeRobot(B, miswire.parse("offset:5/0.05", B.n), ch, max_s=90):
        rc, out, err = ctl("commission", "--build", "paper-n8", "--can-interface", "virtual", "--can-channel", ch,
                           "--out", str(out_file))
    assert rc == 1 and "unverified" in err
    assert "[mapping_unchecked]" in out and "[yaw_offset] segment 5" in out
    cal = load_build(out_file).raw["calibration"]
    assert cal["verified"] is False and abs(cal["yaw_offset_rad"][4] - 0.05) < 0.01


def test_commission_refuses_to_run_with_another_master_on_the_bus(tmp_path):
    ch = channel()
    stop = threading.Event()

    def other_master():  # a daemon still running: Commands + Syncs at 100 Hz
        bus = can.Bus(interface="virtual", channel=ch)
        k = 0
        end = time.monotonic() + 10
        while not stop.is_set() and time.monotonic() < end:
            arb, data = fp.encode(fp.Sync(k & 0xFFFF))
            bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
            k += 1
            time.sleep(0.01)
        bus.shutdown()

    t = threading.Thread(target=other_master, daemon=True)
    with RealtimeRobot(B, miswire.parse("", B.n), ch, max_s=20) as robot:
        listener = Listener(ch)
        t.start()
        rc, out, err = ctl("commission", "--build", "paper-n8", "--can-interface", "virtual", "--can-channel", ch,
                           "--out", str(tmp_path / "cal.yaml"))
        stop.set()
        t.join(2)
        final = robot.final()
    assert rc == 1
    assert "another master on the bus" in err and "systemctl stop amrd" in err and "nothing written" in err
    assert not (tmp_path / "cal.yaml").exists()
    assert not [m for m in listener.host_frames() if isinstance(m, fp.Command) and m.enable]  # nothing enabled
    assert set(final["node_states"]) == {"PRE_OPERATIONAL"}


def test_commission_ctrl_c_stops_and_leaves_every_node_disabled_and_grounded(tmp_path):
    ch = channel()
    with RealtimeRobot(B, miswire.parse("", B.n), ch, max_s=30) as robot:
        timer = threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGINT))
        timer.start()
        t0 = time.monotonic()
        rc, out, err = ctl("commission", "--build", "paper-n8", "--can-interface", "virtual", "--can-channel", ch,
                           "--out", str(tmp_path / "cal.yaml"))
        timer.cancel()
        wall = time.monotonic() - t0
        time.sleep(0.1)
        final = robot.final()
    assert rc == 1 and "interrupted by the operator" in err and wall < 5
    assert not (tmp_path / "cal.yaml").exists()
    assert set(final["node_states"]) == {"PRE_OPERATIONAL"} and not any(final["lifted"])


def test_commission_out_file_exists_refused_before_anything_moves(build_file, tmp_path):
    ch = channel()
    existing = tmp_path / "taken.yaml"
    existing.write_text("mine\n")
    listener = Listener(ch)
    rc, out, err = ctl("commission", "--build", str(build_file), "--can-interface", "virtual", "--can-channel", ch,
                       "--out", str(existing))
    assert rc == 2 and err.count("\n") == 1 and "the file exists" in err
    assert existing.read_text() == "mine\n" and listener.host_frames() == []


def test_commission_pose_without_stream_is_one_line_and_sends_nothing():
    ch = channel()
    ep = f"tcp/127.0.0.1:{free_port()}"
    listener = Listener(ch)
    with RealtimeRobot(B, miswire.parse("", B.n), ch, pose_endpoint=ep, pose_hz=0.01, max_s=10):
        time.sleep(0.2)  # the peer is there but publishes nothing within the wait
        rc, out, err = ctl("commission", "--build", "paper-n8", "--can-interface", "virtual", "--can-channel", ch,
                           "--pose", connect=ep)
    assert rc == 3 and err.count("\n") == 1 and "no fresh pose" in err
    assert not [m for m in listener.host_frames() if isinstance(m, fp.Command)]


@pytest.mark.parametrize("argv, code, text", [
    (["--build", "no-such-build"], 2, "no shipped build named"),
    (["--build", "paper-n8", "--can-interface", "udp_multicast"], 2, "udp_multicast is not allowed"),  # as amrd run
    (["--build", "paper-n8", "--out", "/nonexistent-folder/x.yaml"], 2, "does not exist"),
])
def test_commission_user_errors_are_one_line(argv, code, text):
    rc, out, err = ctl("commission", *argv)
    assert rc == code and err.count("\n") == 1 and text in err and "Traceback" not in err


def test_commission_fd_build_speaks_protocol_2_on_the_bus(tmp_path):
    """An FD build is commissioned (protocol 2), not refused: on a channel where nothing answers, the
    procedure reaches the bus and reports every node missing (the FD procedure itself: tests/hil/test_commission.py)."""
    import yaml

    p = tmp_path / "fd.yaml"
    p.write_text(yaml.safe_dump(B.with_changes(can={"fd": True}).raw, sort_keys=False))
    rc, out, err = ctl("commission", "--build", str(p), "--can-interface", "virtual",
                       "--can-channel", f"amrctl-fd-{uuid.uuid4().hex[:10]}")
    assert rc == 1 and "can.fd" not in err and "commissioning paper-n8" in err
    assert out.count("[missing_node]") == B.n


def test_realtime_wait_is_bounded_and_aborts_once():
    from amrd.commission.procedure import Abort

    now = [0.0]
    slept = []

    def sleep(s):
        slept.append(s)
        now[0] += s

    w = RealtimeWait(0.05, clock=lambda: now[0], sleep=sleep)
    for _ in range(4):
        w(0.01)
    assert all(s <= 0.01 + 1e-12 for s in slept)
    with pytest.raises(Abort, match="took longer than"):
        for _ in range(10):
            w(0.01)
    w(0.01)  # raised once: the grounding that follows is not cut short
    now[0] += 1.0  # a stall of many periods: no burst of zero-length waits, the schedule restarts
    w(0.01)
    assert slept[-1] == pytest.approx(0.01) and w.late_periods == 1


def test_amrctl_start_force_sends_force_true_and_plain_start_sends_nothing():
    from amrd.ctl.parser import build_parser
    from amrd.ctl.request import command_request

    assert command_request(build_parser().parse_args(["start", "--force"])) == ("start", {"force": True})
    assert command_request(build_parser().parse_args(["start"])) == ("start", None)
