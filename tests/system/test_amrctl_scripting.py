"""amrctl in scripts: closed pipes, status exit codes by state, monitor as lines / JSON lines, hz, echo --field,
shell completion, examples in every verb's --help. Against the fake daemon of test_amrctl (loopback only)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

from amrd import payloads  # noqa: E402
from amrd.ctl.main import build_parser  # noqa: E402
from amrd.testing.inprocess import run_amrctl as run  # noqa: E402
from amrd.ctl.examples import EXAMPLES  # noqa: E402
from amrd.ctl.stream import field_of, rate_stats  # noqa: E402
from test_amrctl import daemon  # noqa: E402,F401  (the fake daemon, one per module)

BIN = Path(sys.executable).parent


@pytest.fixture
def fake(daemon):
    daemon.stopping.clear()  # a test may end its publisher early
    daemon.requests.clear()
    daemon.replies.clear()
    return daemon




def _closed_stdout(argv: list[str]) -> subprocess.CompletedProcess:
    """Run with stdout a pipe whose reader is gone (what `| head -1` leaves once head exits): every write fails."""
    r_fd, w_fd = os.pipe()
    os.close(r_fd)
    try:
        return subprocess.run(argv, stdout=w_fd, stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(w_fd)


def test_closed_pipe_is_quiet(fake):
    """The reader of stdout has gone: no 'Broken pipe' message, no traceback, exit 141 (as a SIGPIPE death)."""
    for verb in (["status"], ["status", "--json"], ["config"], ["config", "--json"], ["list"]):
        r = _closed_stdout([str(BIN / "amrctl"), *fake.args, *verb])
        assert r.returncode == 141, (verb, r.stderr)
        assert r.stderr == "", (verb, r.stderr)


def test_closed_pipe_other_commands(fake, tmp_path):
    for argv in (["amrd", "install-service", "--dry-run", "--prefix", str(tmp_path)], ["amrd", "--help"],
                 ["amr-hil", "--help"], ["amr-hil", "list"], ["amrctl", "--help"], ["amrctl", "completion", "bash"]):
        r = _closed_stdout([str(BIN / argv[0]), *argv[1:]])
        assert r.stderr == "", (argv, r.stderr)
        # argparse's help: CPython 3.11.7's argparse ignores the failed write and exits 0; 3.11.2's (Debian 12's)
        # raises it, and quiet_pipe makes it 141. Either way, not a word on stderr.
        assert r.returncode in ((0, 141) if argv[-1] == "--help" else (141,)), argv
    th = fake.publish(duration=8.0)  # the child's start-up (imports, session) takes seconds under load
    r = _closed_stdout([str(BIN / "amrctl"), *fake.args, "monitor", "--json", "--duration", "6"])
    fake.stopping.set()
    th.join(timeout=3)
    assert r.returncode == 141 and r.stderr == "", r.stderr


@pytest.mark.parametrize("state, code", [("IDLE", 0), ("RUNNING", 0), ("STOPPED", 0), ("FAULT", 4), ("ESTOP", 5),
                                         ("WARMING", 1)])
def test_status_exit_code_by_state(fake, state, code):
    fake.replies["status"] = payloads.reply_ok({"state": state, "faults": []})
    rc, out, err = run(fake.args + ["status"])
    assert rc == code, err
    assert state in out
    rc, out, _ = run(fake.args + ["status", "--json"])
    assert rc == code and json.loads(out)["state"] == state


def test_status_no_daemon_exit_3():
    from amrd.io.zenoh.config import free_port

    rc, _, err = run(["-e", f"tcp/127.0.0.1:{free_port()}", "--no-multicast-scouting", "--timeout", "0.5", "status"])
    assert rc == 3 and "cannot reach amrd" in err


def _stop(fake, th) -> None:
    fake.stopping.set()
    th.join(timeout=3)


def test_monitor_json_lines(fake):
    th = fake.publish(duration=10.0)  # longer than amrctl's start-up under load; ended when it is done
    rc, out, err = run(fake.args + ["monitor", "--json", "--duration", "1.0"])
    _stop(fake, th)
    assert rc == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    kinds = [x["key"] for x in lines]
    assert kinds.count("amr/amr1/state") >= 10 and kinds.count("amr/amr1/event") >= 1
    assert all(isinstance(x["rx"], float) and isinstance(x["payload"], dict) for x in lines)
    states = [x["payload"]["seq"] for x in lines if x["key"].endswith("/state")]
    assert states == sorted(states)


def test_monitor_piped_prints_lines(fake):
    """Not a terminal (a StringIO, no console): a line per telemetry sample period and per event, no cursor
    control, not cut at 80 columns."""
    th = fake.publish(duration=10.0)
    rc, out, err = run(fake.args + ["monitor", "--duration", "1.0"])
    _stop(fake, th)
    assert rc == 0, err
    assert "\x1b[" not in out
    states = [x for x in out.splitlines() if " state=" in x]
    events = [x for x in out.splitlines() if " event=mode_switch" in x]
    assert len(states) >= 5 and len(events) >= 1
    assert "state=RUNNING" in states[-1] and "lifted=3,4" in states[-1] and "robot=amr1" in states[-1]
    rc, out, err = run(fake.args + ["monitor", "--all", "--duration", "0.8"])
    assert rc == 0, err


def test_monitor_all_piped_not_cut(fake):
    th = fake.publish(duration=6.0)
    r = subprocess.run([str(BIN / "amrctl"), *fake.args, "monitor", "--all", "--duration", "2.0"],
                       capture_output=True, text=True, timeout=30, env={**os.environ, "COLUMNS": "80"})
    fake.stopping.set()
    th.join(timeout=3)
    assert r.returncode == 0, r.stderr
    lines = [x for x in r.stdout.splitlines() if " state=" in x]
    assert lines and max(len(x) for x in lines) > 80
    assert all(x.startswith("robot=amr1 ") for x in lines)


def test_hz_reports_the_rate(fake):
    th = fake.publish(duration=10.0, hz=50.0)
    rc, out, err = run(fake.args + ["hz", "state", "--duration", "2.2", "--json"])
    _stop(fake, th)
    assert rc == 0, err
    rows = [json.loads(x) for x in out.splitlines()]
    assert len(rows) >= 2 and all(r["key"] == "amr/amr1/state" for r in rows)
    rate = rows[-1]["rate_hz"]
    assert 20.0 < rate < 60.0  # 50 Hz published from a Python thread under load
    rc, out, err = run(fake.args + ["hz", "state", "--duration", "1.1"])
    assert rc == 1 and "no sample on amr/amr1/state" in err


def test_rate_stats():
    s = rate_stats([0.0, 0.01, 0.02, 0.04])
    assert s["window"] == 4 and s["min_s"] == pytest.approx(0.01) and s["max_s"] == pytest.approx(0.02)
    assert s["rate_hz"] == pytest.approx(3 / 0.04)
    assert rate_stats([1.0]) is None


def test_echo_field(fake):
    th = fake.publish(duration=8.0)
    rc, out, err = run(fake.args + ["echo", "state", "--field", "timing.lateness_us.p99", "--count", "3",
                                    "--duration", "2"])
    assert rc == 0, err
    assert out.splitlines() == ["400.0"] * 3
    rc, out, err = run(fake.args + ["echo", "state", "--field", "state", "--count", "2", "--duration", "2"])
    assert rc == 0 and out.splitlines() == ["RUNNING", "RUNNING"]
    rc, out, err = run(fake.args + ["echo", "state", "--count", "1", "--duration", "2"])
    assert rc == 0 and json.loads(out)["state"] == "RUNNING"
    rc, out, err = run(fake.args + ["echo", "state", "--field", "nope", "--count", "2", "--duration", "2"])
    fake.stopping.set()
    th.join(timeout=3)
    assert rc == 1 and "has the field 'nope'" in err and "timing" in err
    rc, _, err = run(fake.args + ["echo", "bogus"])
    assert rc == 2 and "not a stream" in err


def test_field_of():
    doc = {"w": [1.0, 2.0, 3.0], "timing": {"lateness_us": {"p99": 4}}}
    assert field_of(doc, "w.1") == 2.0 and field_of(doc, "w.-1") == 3.0
    assert field_of(doc, "timing.lateness_us.p99") == 4
    for bad in ("w.3", "x", "timing.p99", "w.a"):
        with pytest.raises(KeyError):
            field_of(doc, bad)


def test_completion_scripts_parse_and_complete(tmp_path):
    rc, out, _ = run(["completion", "bash"])
    assert rc == 0
    path = tmp_path / "amrctl.bash"
    path.write_text(out)
    subprocess.run(["bash", "-n", str(path)], check=True, timeout=10)

    def complete(*words):
        script = (f"source {path}; COMP_WORDS=({' '.join(repr(w) for w in words)}); COMP_CWORD={len(words) - 1}; "
                  "_amrctl; echo \"${COMPREPLY[*]}\"")
        return subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=10,
                              check=True).stdout.split()

    assert complete("amrctl", "-r", "amr2", "tra") == ["trajectory"]
    assert set(complete("amrctl", "")) >= {"status", "monitor", "hz", "echo", "--connect", "--robot"}
    assert complete("amrctl", "trajectory", "--path-frame", "") == ["start", "world"]
    assert complete("amrctl", "echo", "state", "--fi") == ["--field"]
    assert set(complete("amrctl", "completion", "")) == {"bash", "zsh", "-h", "--help"}
    rc, out, _ = run(["completion", "zsh"])
    assert rc == 0 and out.startswith("#compdef amrctl") and "bashcompinit" in out
    zsh = shutil.which("zsh")
    if zsh:
        (tmp_path / "amrctl.zsh").write_text(out)
        subprocess.run([zsh, "-n", str(tmp_path / "amrctl.zsh")], check=True, timeout=10)


def test_every_verb_has_examples():
    p = build_parser()
    verbs = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction").choices
    assert set(verbs) == set(EXAMPLES), set(verbs) ^ set(EXAMPLES)
    for verb, sp in verbs.items():
        text = sp.format_help()
        assert "examples:" in text and f"amrctl {verb}" in text.split("examples:")[1], verb


def test_serve_banner_gives_every_connect_flag():
    """The hint of `amr-hil run --serve` parses as amrctl invocations that reach the served robot."""
    import shlex

    from hil.run.serve import banner

    for user in (None, "operator"):
        hint = banner("tcp/127.0.0.1:7999", "amr7", "paper-n8", "paper", None, user)[1]
        cmds = hint.split("try: ", 1)[1].split(" ; ")
        assert len(cmds) == 3
        for c in cmds:
            a = build_parser().parse_args(shlex.split(c)[1:])
            assert a.connect == ["tcp/127.0.0.1:7999"] and a.robot == "amr7" and a.no_multicast_scouting
            assert a.user == user and (a.password_file is not None) == (user is not None)
        assert [build_parser().parse_args(shlex.split(c)[1:]).verb for c in cmds] == ["status", "trajectory", "start"]


def test_hil_help_hides_the_internal_stepper():
    r = subprocess.run([str(BIN / "amr-hil"), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "stepper" not in r.stdout and "SUPPRESS" not in r.stdout
    r = subprocess.run([str(BIN / "amr-hil"), "stepper", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "--zenoh-port" in r.stdout


def test_fleet_banner_gives_the_router_endpoint():
    """`amr-hil fleet` prints the router it started and amrctl commands that reach every robot through it."""
    import shlex

    from hil.studies.fleet import Fleet, FleetOptions

    for auth in (None, ("room", "pw")):
        f = Fleet(FleetOptions(robots=3, router="tcp/127.0.0.1:7555", room_auth=auth))
        up, hint = f.banner()
        assert "tcp/127.0.0.1:7555" in up and "amr1, amr2, amr3" in up
        cmds = hint.split("try: ", 1)[1].split(" ; ")
        parsed = [build_parser().parse_args(shlex.split(c)[1:]) for c in cmds]
        assert [a.verb for a in parsed] == ["list", "monitor", "status"] and parsed[1].all
        assert all(a.connect == ["tcp/127.0.0.1:7555"] and a.no_multicast_scouting for a in parsed)
        assert all(a.user == (auth[0] if auth else None) for a in parsed)
