"""Regression tests of the zenoh side: stale poses that look fresh, a second daemon on the same
robot name, raw zenoh errors and amrctl's credentials and plot errors.

Daemon cases run in lock-step (tests/standin.LockStep: virtual time, poses stamped on a wall clock
tied to it); CLI cases run as subprocesses with timeouts and assert the exit code, one stderr line
and no traceback or library internals."""
from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from amrd.runtime.safety import PoseGuard, RateLimit
from amrd.testing.lockstep import LockStep, standin_build as make_build

ROOT = Path(__file__).resolve().parents[2]


# ====================================================================== pose freshness (pure guard)
def guard(**kw):
    args = dict(max_jump_m=0.05, max_jump_rad=0.5, timeout_s=0.2, clock_skew_s=0.05)
    args.update(kw)
    return PoseGuard(**args)


def test_guard_repeated_seq_is_not_new():
    g = guard()
    wall, now = 1_700_000_000.0, 10.0
    assert g.check_fresh(5, wall, wall, now, running=True).ok
    g.accept([0, 0, 0], now, 5, 0.0)
    v = g.check_fresh(5, wall + 0.01, wall + 0.01, now + 0.01, running=True)
    assert not v.ok and v.kind == "seq_repeat"
    v = g.check_fresh(5, wall + 0.01, wall + 0.01, now + 0.01, running=False)
    assert not v.ok and v.kind == "seq_repeat"  # an equal seq is never new, RUNNING or not


def test_guard_stamp_older_than_timeout_plus_skew_is_stale():
    g = guard()
    wall = 1_700_000_000.0
    assert g.check_fresh(1, wall - 0.24, wall, 0.0, running=True).ok  # 0.24 <= 0.2 + 0.05
    v = g.check_fresh(1, wall - 0.26, wall, 0.0, running=True)
    assert not v.ok and v.kind == "stale_stamp" and "pose_timeout_s" in v.reason
    v = g.check_fresh(1, wall - 30.0, wall, 0.0, running=False)
    assert not v.ok and v.kind == "stale_stamp"


def test_guard_stamp_in_the_future_beyond_skew_is_rejected():
    g = guard()
    wall = 1_700_000_000.0
    assert g.check_fresh(1, wall + 0.04, wall, 0.0, running=True).ok
    v = g.check_fresh(1, wall + 0.06, wall, 0.0, running=True)
    assert not v.ok and v.kind == "future_stamp" and "pose_clock_skew_s" in v.reason


def test_guard_missing_or_1970_stamp_is_rejected():
    g = guard()
    wall = 1_700_000_000.0
    assert g.check_fresh(1, 0.0, wall, 0.0, running=False).kind == "no_stamp"
    assert g.check_fresh(1, 1.0, wall, 0.0, running=False).kind == "stale_stamp"


def test_guard_seq_reset_accepted_only_when_not_running():
    g = guard()
    wall, now = 1_700_000_000.0, 10.0
    g.accept([0, 0, 0], now, 1000, 0.0)
    assert g.check_fresh(1, wall, wall, now + 0.05, running=True).kind == "seq_repeat"
    assert g.check_fresh(1, wall, wall, now + 0.3, running=True).kind == "seq_repeat"
    v = g.check_fresh(1, wall, wall, now + 0.05, running=False)
    assert v.ok and v.seq_reset


def test_guard_age_counts_from_the_capture_not_the_arrival():
    g = guard()
    g.accept([0, 0, 0], 10.0, 1, 0.15)
    assert g.age(10.0) == pytest.approx(0.15)
    assert not g.stale(10.04) and g.stale(10.06)


def test_rate_limit_reports_once_per_interval_and_counts_the_rest():
    r = RateLimit(1.0)
    assert r.due("a", 0.0) == (True, 0)
    assert [r.due("a", 0.1 * i)[0] for i in range(1, 10)] == [False] * 9
    assert r.due("b", 0.5) == (True, 0)
    assert r.due("a", 1.0) == (True, 9)


# ====================================================================== pose freshness (daemon)
@pytest.fixture
def ls():
    h = LockStep(make_build())
    yield h
    h.close()


def running(h):
    h.step(3)
    assert h.cmd("trajectory", {"type": "line", "speed": 0.02})["ok"]
    r = h.apply("start")
    assert r["ok"], r
    h.step(5)
    assert h.d.state == "RUNNING"
    return h


def steps_for(h, seconds):
    return int(math.ceil(seconds / h.d.period)) + 3


def test_same_seq_with_30s_old_stamp_does_not_keep_running(ls):
    running(ls)
    ls.pose_paused = True
    seq = ls.seq
    timeout = ls.build.safety.pose_timeout_s
    for _ in range(steps_for(ls, timeout)):
        ls.publish_pose(seq=seq, stamp=ls.wall.now() - 30.0)
        ls.step()
    assert ls.d.state == "STOPPED" and "stale" in ls.d.stop_reason
    st = ls.d.status()
    assert st["pose_age_s"] > timeout
    assert ls.d.counters["pose_stale_stamp"] + ls.d.counters["pose_seq_repeat"] >= steps_for(ls, timeout) - 1


def test_same_seq_with_fresh_stamp_is_not_new(ls):
    running(ls)
    ls.pose_paused = True
    seq = ls.seq
    timeout = ls.build.safety.pose_timeout_s
    for _ in range(steps_for(ls, timeout)):
        ls.publish_pose(seq=seq)  # stamped now, but the same sample
        ls.step()
    assert ls.d.state == "STOPPED" and "stale" in ls.d.stop_reason
    assert ls.d.counters["pose_seq_repeat"] >= steps_for(ls, timeout) - 1
    assert ls.d.pose_seq == seq


def test_advancing_seq_with_30s_old_stamps_stops_the_robot(ls):
    running(ls)
    ls.pose_paused = True
    timeout = ls.build.safety.pose_timeout_s
    for _ in range(steps_for(ls, timeout)):
        ls.publish_pose(stamp=ls.wall.now() - 30.0)
        ls.step()
    assert ls.d.state == "STOPPED"
    assert ls.d.counters["pose_stale_stamp"] >= steps_for(ls, timeout) - 1


def test_stamp_in_the_future_beyond_the_clock_offset_limit_is_rejected(ls):
    lim = ls.build.safety.pose_clock_offset_max_s
    ls.pose_paused = True
    for _ in range(5):
        ls.publish_pose(stamp=ls.wall.now() + lim + 0.5)
        ls.step()
    assert ls.d.w is None  # never accepted
    assert ls.d.counters["pose_future_stamp"] == 5
    ev = ls.kinds("pose_not_fresh")
    assert ev and ev[0]["detail"]["kind"] == "future_stamp" and "clock" in ev[0]["msg"]


def test_stamp_jumping_into_the_future_beyond_skew_while_running_is_rejected(ls):
    """Against the offset learnt before the start: one sample skew + 0.5 s ahead of the stream is refused
    (while RUNNING only accepted samples teach the offset; still, a stepped mocap clock is learnt at once)."""
    skew = ls.build.safety.pose_clock_skew_s
    running(ls)
    seq = ls.d.pose_seq
    ls.pose_paused = True
    ls.publish_pose(stamp=ls.wall.now() + skew + 0.5)
    ls.step()
    assert ls.d.pose_seq == seq and ls.d.counters["pose_future_stamp"] == 1


def test_stamp_within_skew_is_accepted(ls):
    skew = ls.build.safety.pose_clock_skew_s
    ls.pose_paused = True
    ls.publish_pose(stamp=ls.wall.now() + 0.5 * skew)
    ls.step()
    assert ls.d.w is not None and ls.d.counters["pose_future_stamp"] == 0


def test_1970_stamp_never_enters_the_latency_figure(ls):
    running(ls)
    ls.pose_paused = True
    for _ in range(5):
        ls.publish_pose(stamp=1.0)
        ls.step()
    ls.pose_paused = False
    ls.step(5)
    p2c = ls.d.stats["pose_to_can_us"]
    assert p2c["n"] > 0 and p2c["max"] < 1e6  # under a second: only stamps that passed the check
    assert ls.d.counters["pose_stale_stamp"] == 5


def test_pose_age_counts_from_the_stamp(ls):
    ls.step(5)  # the source's clock learnt: synchronised
    ls.pose_paused = True
    ls.publish_pose(stamp=ls.wall.now() - 0.12)
    ls.step()
    # the tick read it at the same clock time it was stamped 0.12 s before; one period has passed since
    assert ls.d.status()["pose_age_s"] == pytest.approx(0.12 + ls.d.period, abs=1e-6)


def test_not_fresh_reports_are_rate_limited(ls):
    ls.pose_paused = True
    n = int(2.0 / ls.d.period)  # 2 s of stale samples at the control rate
    for _ in range(n):
        ls.publish_pose(stamp=ls.wall.now() - 30.0)
        ls.step()
    ev = [e for e in ls.kinds("pose_not_fresh") if e["detail"]["kind"] == "stale_stamp"]
    assert 2 <= len(ev) <= 3
    assert ls.d.counters["pose_stale_stamp"] == n
    assert "more since the last report" in ev[-1]["msg"]


def test_mocap_restart_seq_reset_accepted_while_idle(ls):
    ls.step(5)
    assert ls.d.pose_seq == 5
    ls.pose_paused = True
    ls.publish_pose(seq=1)
    ls.step()
    assert ls.d.pose_seq == 1 and ls.d.counters["pose_seq_reset"] == 1
    assert ls.kinds("pose_seq_reset")


def test_mocap_restart_seq_reset_refused_while_running_until_the_timeout(ls):
    running(ls)
    ls.pose_paused = True
    ls.publish_pose(seq=10_000)  # a long-running mocap
    ls.step()
    last = ls.seq
    ls.publish_pose(seq=1)
    ls.step()
    assert ls.d.pose_seq == last and ls.d.counters["pose_seq_repeat"] == 1
    assert ls.d.state == "RUNNING"
    # the restarted stream goes on from 2, 3, ...: still behind the last accepted seq, so the robot
    # stops once the last accepted capture is older than pose_timeout_s; then the restart is taken
    timeout = ls.build.safety.pose_timeout_s
    for i in range(steps_for(ls, timeout) + 2):
        ls.publish_pose(seq=2 + i)
        ls.step()
    assert ls.d.state == "STOPPED" and "stale" in ls.d.stop_reason
    assert ls.d.counters["pose_seq_reset"] == 1 and ls.d.pose_seq < last


# ====================================================================== one-line errors (CLI subprocesses)
PY = sys.executable
CLI_TIMEOUT_S = 60


def cli(args, env_extra=None, timeout=CLI_TIMEOUT_S, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop(PASSWORD_ENV, None)
    env.update(env_extra or {})
    return subprocess.run([PY, *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd or ROOT)


AMRCTL = ["-c", "import sys; from amrd.ctl.main import main; sys.exit(main())"]
AMRD = ["-m", "amrd.cli.main"]
PASSWORD_ENV = "AMRCTL_PASSWORD"


def one_line_error(p, code, *needles):
    """Exit code `code`, exactly one stderr line naming what to fix, no traceback or library internals."""
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode == code, (p.returncode, p.stderr)
    assert len(lines) == 1, p.stderr
    for bad in ("Traceback", "ZError", ".rs", "Json5Err", "os error"):
        assert bad not in p.stderr, p.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def busy_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    yield s.getsockname()[1]
    s.close()


def ctl(*args, **kw):
    return cli(AMRCTL + ["--no-multicast-scouting", "--timeout", "0.5", *args], **kw)


def test_amrctl_connect_endpoint_without_protocol():
    one_line_error(ctl("-e", "127.0.0.1:7447", "status"), 2, "tcp/HOST:PORT".replace("tcp/", "PROTO/"), "127.0.0.1:7447")


def test_amrctl_listen_endpoint_malformed():
    one_line_error(ctl("-e", "tcp/127.0.0.1:7447", "-l", "tcp/127.0.0.1:notaport", "status"), 2, "-l/--listen", "port")


def test_amrctl_missing_zenoh_config_file(tmp_path):
    one_line_error(ctl("-c", str(tmp_path / "missing.json5"), "status"), 2, "missing.json5", "no such file")


def test_amrctl_invalid_zenoh_config_file(tmp_path):
    f = tmp_path / "bad.json5"
    f.write_text("{ mode: 'peer', bogus: 1 ")
    one_line_error(ctl("-c", str(f), "status"), 2, "bad.json5", "line 1")


def test_amrctl_unreachable_daemon_one_line():
    one_line_error(ctl("-e", f"tcp/127.0.0.1:{free_port()}", "status"), 3, "nothing is listening")


def test_amrctl_listen_port_in_use(busy_port):
    one_line_error(ctl("-m", "peer", "-l", f"tcp/127.0.0.1:{busy_port}", "-e", f"tcp/127.0.0.1:{free_port()}", "status"),
                   2, f"tcp/127.0.0.1:{busy_port}", "in use")


def test_amrctl_user_without_password_refused():
    one_line_error(ctl("-e", f"tcp/127.0.0.1:{free_port()}", "--user", "operator", "status"), 2,
                   "--password-file", PASSWORD_ENV)


def test_amrctl_password_without_user_refused():
    one_line_error(ctl("-e", f"tcp/127.0.0.1:{free_port()}", "--password", "x", "status"), 2, "--user")


def test_amrctl_password_file_missing(tmp_path):
    one_line_error(ctl("--user", "operator", "--password-file", str(tmp_path / "nope"), "status"), 2, "nope")


def test_amrctl_plot_binary_file(tmp_path):
    f = tmp_path / "rec.jsonl"
    f.write_bytes(bytes(range(256)) * 4)
    one_line_error(cli(AMRCTL + ["plot", str(f), "--out", str(tmp_path / "figs")]), 1, "not a recording")


def test_amrctl_plot_out_is_an_existing_file(tmp_path):
    f = tmp_path / "rec.jsonl"
    f.write_text('{"key":"amr/amr1/state","rx":1,"payload":{}}\n')
    out = tmp_path / "figs"
    out.write_text("")
    one_line_error(cli(AMRCTL + ["plot", str(f), "--out", str(out)]), 1, "--out", "not a folder")


def test_amrctl_plot_empty_recording(tmp_path):
    f = tmp_path / "rec.jsonl"
    f.write_text("")
    one_line_error(cli(AMRCTL + ["plot", str(f), "--out", str(tmp_path / "figs")]), 1, "--build")


# ---- amrd run
def build_file(tmp_path, name="b.yaml", **zenoh):
    """paper-n8 with inline selection (fast start) and the given zenoh keys."""
    import yaml

    from amrd.build.config import load_build

    doc = load_build("paper-n8").raw
    doc = json.loads(json.dumps(doc))
    doc["realtime"]["selection_worker"] = "inline"
    doc["realtime"]["freeze_gc"] = False
    doc["zenoh"].update(zenoh)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return str(p)


def amrd_run(cfg, *args, timeout=CLI_TIMEOUT_S):
    return cli(AMRD + ["run", "--config", cfg, "--can-interface", "virtual", "--can-channel",
                       f"hz-{os.getpid()}-{time.monotonic_ns()}", *args], timeout=timeout)


def test_amrd_run_listen_endpoint_without_protocol(tmp_path):
    one_line_error(amrd_run(build_file(tmp_path), "-l", "127.0.0.1:7447", "--max-seconds", "1"), 2,
                   "zenoh.listen", "PROTO/HOST:PORT")


def test_amrd_run_missing_zenoh_config_file(tmp_path):
    cfg = build_file(tmp_path, config_file=str(tmp_path / "missing.json5"),
                     listen=[f"tcp/127.0.0.1:{free_port()}"])
    one_line_error(amrd_run(cfg, "--max-seconds", "1"), 2, "missing.json5")


def test_amrd_run_listen_port_in_use(tmp_path, busy_port):
    one_line_error(amrd_run(build_file(tmp_path), "-l", f"tcp/127.0.0.1:{busy_port}", "--max-seconds", "1"), 1,
                   f"tcp/127.0.0.1:{busy_port}", "in use")


# ====================================================================== two daemons, one robot
def test_second_daemon_same_robot_refused_exit_2(tmp_path):
    """A daemon holds amr/amr1/alive; a second `amrd run` with the same robot name that reaches it over
    zenoh refuses to start (exit 2, one line) and the first keeps running."""
    port_a, port_b = free_port(), free_port()
    cfg = build_file(tmp_path, listen=[f"tcp/127.0.0.1:{port_a}"])
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    err_a = open(tmp_path / "a.err", "w+")
    a = subprocess.Popen([PY, *AMRD, "run", "--config", cfg, "--can-interface", "virtual", "--can-channel",
                          f"hz-a-{os.getpid()}", "--max-seconds", "40"], stderr=err_a, env=env, cwd=ROOT)
    try:
        end = time.monotonic() + 30
        while "Hz, robot amr1" not in (tmp_path / "a.err").read_text():
            assert a.poll() is None and time.monotonic() < end, (tmp_path / "a.err").read_text()
            time.sleep(0.1)
        start = next(ln for ln in (tmp_path / "a.err").read_text().splitlines() if "Hz, robot amr1" in ln)
        assert re.search(r", python 3\.\d+\.\d+ (static|shared) \(/", start), start  # the interpreter it runs on
        p = amrd_run(cfg, "-l", f"tcp/127.0.0.1:{port_b}", "-e", f"tcp/127.0.0.1:{port_a}", "--max-seconds", "5")
        one_line_error(p, 2, "another amrd", "amr1", "zenoh.robot")
        assert a.poll() is None  # the first daemon is untouched
        # a different robot name on the same network starts
        cfg2 = build_file(tmp_path, "b2.yaml", robot="amr2", listen=[f"tcp/127.0.0.1:{port_b}"],
                          connect=[f"tcp/127.0.0.1:{port_a}"])
        p2 = amrd_run(cfg2, "--max-seconds", "1")
        assert p2.returncode == 0, p2.stderr
    finally:
        a.terminate()
        try:
            a.wait(15)
        except subprocess.TimeoutExpired:
            a.kill()
            a.wait(5)
        err_a.close()
    assert a.returncode == 0, (tmp_path / "a.err").read_text()


def test_second_daemon_in_process_refused_before_declaring_anything():
    """ZenohLink.open refuses (StartRefused) before it declares its queryable: a `start` query reaches one daemon."""
    import can

    from amrd.io.zenoh.config import make_config
    from amrd.runtime.daemon import Daemon
    from amrd.io.links import make_daemon
    from amrd.runtime.ports import StartRefused

    zenoh = pytest.importorskip("zenoh")
    port = free_port()
    b = make_build()
    ch = b.can.channel
    bus_a, bus_b = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    first = make_daemon(b, can_bus=bus_a, zenoh_config=make_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"]))
    first.open()
    s = None
    try:
        second = make_daemon(b, can_bus=bus_b, zenoh_config=make_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]))
        with pytest.raises(StartRefused, match="another amrd already runs robot 'amr1'"):
            second.open()
        second.close()
        s = zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
        replies = [r for r in s.get("amr/amr1/cmd/status", timeout=1.0) if r.ok is not None]
        assert len(replies) == 1
        assert len(list(s.liveliness().get("amr/amr1/alive", timeout=1.0))) == 1
    finally:
        if s is not None:
            s.close()
        first.close()
        bus_a.shutdown()
        bus_b.shutdown()


def test_amrctl_password_from_file_or_environment_reaches_the_daemon(tmp_path):
    """With the shipped usrpwd + ACL config: --password-file and $AMRCTL_PASSWORD authenticate the
    operator (status answered); a wrong password gets no session (exit 3, one line)."""
    import can

    from amrd.io.links import make_daemon

    from amrd.io.zenoh.config import make_config
    from amrd.runtime.daemon import Daemon

    users = tmp_path / "users.txt"
    users.write_text("amrd:d-secret\noperator:op-secret\n")
    port = free_port()
    conf = make_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], config_file=str(ROOT / "systemd" / "zenoh-robot.json5"),
                       extra={"transport/auth/usrpwd/dictionary_file": str(users),
                              "transport/auth/usrpwd/password": "d-secret"})
    b = make_build()
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    d = make_daemon(b, can_bus=bus, zenoh_config=conf)
    d.open()
    try:
        pw = tmp_path / "pw"
        pw.write_text("op-secret\n")
        ep = ["-e", f"tcp/127.0.0.1:{port}", "--timeout", "2"]
        p = cli(AMRCTL + ["--no-multicast-scouting", *ep, "--user", "operator", "--password-file", str(pw), "status", "--json"])
        assert p.returncode == 0, p.stderr
        assert json.loads(p.stdout)["state"] == "IDLE"
        p = cli(AMRCTL + ["--no-multicast-scouting", *ep, "--user", "operator", "status", "--json"],
                env_extra={PASSWORD_ENV: "op-secret"})
        assert p.returncode == 0, p.stderr
        p = cli(AMRCTL + ["--no-multicast-scouting", *ep, "--user", "operator", "status"],
                env_extra={PASSWORD_ENV: "wrong"})
        one_line_error(p, 3)
    finally:
        d.close()
        bus.shutdown()
