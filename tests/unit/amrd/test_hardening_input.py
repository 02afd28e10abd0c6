"""Regression tests of bad input: type-confused commands and malformed build files, one per case."""
from __future__ import annotations

import copy
import json
import time
from pathlib import Path

import pytest
import yaml

import firmware_protocol as fp
from amrd import payloads as pl
from amrd.cli.check import check_runnable, load_runnable
from amrd.cli.main import main as amrd_main
from amrd.build.config import ConfigError, load_build, parse_build
from amrd.build.schema import MAX_LINE, MAX_PROBLEMS_SHOWN
from amrd.testing.inprocess import run_main
from amrd.testing.lockstep import LockStep, standin_build as make_build

ROOT = Path(__file__).resolve().parents[3]
PAPER = (ROOT / "amrd" / "build" / "builds" / "paper-n8.yaml").read_text()
LIMITS = pl.CommandLimits(speed_max=0.4, radius_min=0.16)


def doc():
    return copy.deepcopy(load_build("paper-n8").raw)


def config_error(d, runnable=True) -> str:
    with pytest.raises(ConfigError) as ei:
        b = parse_build(d, source="t.yaml")
        if runnable:
            check_runnable(b, "t.yaml")
    return str(ei.value)


def write(tmp_path, name, d) -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d))
    return p


# ============================================================ type confusion, payloads and commands

def test_start_with_bool_version_refused():
    h = LockStep(make_build())
    try:
        h.step(5)
        r = h.cmd("start", b'{"v": true}')
        h.step(3)
        assert not r["ok"] and "cmd/start.v" in r["error"] and "bool" in r["error"]
        assert h.d.state == "IDLE"
        assert h.d.counters["commands_rejected"] == 1
        assert h.apply("start", b'{"v": 1}')["ok"] and h.d.state == "RUNNING"  # the integer 1 starts it
    finally:
        h.close()


def test_start_with_float_version_refused():
    with pytest.raises(pl.PayloadError, match=r"cmd/start\.v: got float 1\.0, expected the integer 1"):
        pl.parse_command("start", b'{"v": 1.0}', LIMITS)


def test_pose_with_bool_version_refused():
    with pytest.raises(pl.PayloadError, match=r"pose\.v: got bool True"):
        pl.parse_pose(b'{"v":true,"w":[0,0,0]}')


def test_pose_with_float_version_refused():
    with pytest.raises(pl.PayloadError, match=r"pose\.v: got float 1\.0"):
        pl.parse_pose(b'{"v":1.0,"w":[0,0,0]}')
    assert pl.parse_pose(b'{"v":1,"w":[0,0,0]}')["w"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("body, field", [
    (b'{"v":1,"seq":1.0,"w":[0,0,0]}', "pose.seq"),
    (b'{"v":1,"seq":true,"w":[0,0,0]}', "pose.seq"),
    (b'{"v":1,"stamp":false,"w":[0,0,0]}', "pose.stamp"),
    (b'{"v":1,"w":[0,true,0]}', "pose.w[1]"),
])
def test_pose_bool_or_float_for_integer_fields_refused(body, field):
    with pytest.raises(pl.PayloadError) as ei:
        pl.parse_pose(body)
    assert str(ei.value).startswith(field + ":")


def test_obstacles_with_bool_coordinate_refused():
    with pytest.raises(pl.PayloadError, match=r"obstacles\.obstacles\[0\]\.p\[0\]: got bool"):
        pl.parse_obstacles(b'{"v":1,"obstacles":[{"p":[true,0.1]}]}')
    with pytest.raises(pl.PayloadError, match=r"obstacles\.v"):
        pl.parse_obstacles(b'{"v":true,"obstacles":[]}')


def test_trajectory_with_bool_speed_refused():
    with pytest.raises(pl.PayloadError, match=r"cmd/trajectory\.speed: got bool True, expected a number"):
        pl.parse_command("trajectory", b'{"type":"line","speed":true}', LIMITS)


def test_unknown_verb_one_line():
    with pytest.raises(pl.PayloadError) as ei:
        pl.parse_command("fly\n" + "x" * 1000, b"", LIMITS)
    msg = str(ei.value)
    assert "\n" not in msg and len(msg) < 200 and "expected one of start, stop" in msg


def test_unknown_keys_named_and_bounded():
    body = json.dumps({f"key{i}" + "k" * 100: i for i in range(200)}).encode()
    with pytest.raises(pl.PayloadError) as ei:
        pl.parse_command("stop", body, LIMITS)
    msg = str(ei.value)
    assert msg.startswith("cmd/stop: unknown field(s) 'key0") and "and 197 more" in msg and len(msg) < 300


def test_arc_radius_below_two_l_refused():
    with pytest.raises(pl.PayloadError, match=r"cmd/trajectory\.radius: got 0\.01, expected \|radius\| >= 0\.16 m"):
        pl.parse_command("trajectory", b'{"type":"arc","speed":0.1,"radius":0.01}', LIMITS)
    assert pl.parse_command("trajectory", b'{"type":"arc","speed":-0.1,"radius":-2}', LIMITS) == \
        {"type": "arc", "speed": -0.1, "radius": -2.0}


def test_payload_duplicate_field_refused():
    with pytest.raises(pl.PayloadError, match="field 'v' appears twice"):
        pl.parse_pose(b'{"v":2,"v":1,"w":[0,0,0]}')


def test_payload_huge_integer_literal_is_a_payload_error():
    with pytest.raises(pl.PayloadError, match="number literal is too long"):
        pl.parse_pose(b'{"v":1,"seq":' + b"9" * 5000 + b',"w":[0,0,0]}')
    with pytest.raises(pl.PayloadError, match=r"pose\.w\[0\]: got an integer of \d+ bits"):
        pl.parse_pose(b'{"v":1,"w":[' + b"9" * 400 + b',0,0]}')


def test_payload_long_value_quoted_short():
    with pytest.raises(pl.PayloadError) as ei:
        pl.parse_pose(json.dumps({"v": 1, "w": ["x" * 50000, 0, 0]}).encode())
    assert len(str(ei.value)) < 150


def test_daemon_replies_with_the_validator_message():
    h = LockStep(make_build())
    try:
        expected = None
        try:
            pl.parse_command("trajectory", b'{"type":"spiral"}', h.d.cmd_limits)
        except pl.PayloadError as e:
            expected = str(e)
        r = h.cmd("trajectory", b'{"type":"spiral"}')
        assert not r["ok"] and r["error"] == expected and "expected one of line, arc, hold, paper" in expected
        assert h.d.cmd_limits.radius_min == pytest.approx(2 * h.build.l)
        assert h.d.cmd_limits.speed_max == pytest.approx(h.build.wheel_rate_max * h.build.r_w)
    finally:
        h.close()


# ============================================================ type confusion, build files

@pytest.mark.parametrize("path, value", [
    (("geometry", "n"), True), (("control", "dT"), True), (("control", "K", 0), False),
    (("geometry", "active_wheels", 0, "axis"), True), (("mass", "segment_kg"), True),
])
def test_build_bool_for_a_number_refused(path, value):
    d = doc()
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    msg = config_error(d, runnable=False)
    assert "bool" in msg or "expected positive numbers" in msg


@pytest.mark.parametrize("path", [("geometry", "n"), ("geometry", "active_wheels", 0, "axis"),
                                  ("can", "bitrate"), ("safety", "can_tx_error_limit")])
def test_build_float_for_an_integer_refused(path):
    d = doc()
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = float(node[path[-1]])
    assert "expected an integer" in config_error(d, runnable=False)


# ============================================================ malformed build files

def test_build_latin1_named_with_offset(tmp_path):
    f = tmp_path / "latin1.yaml"
    f.write_bytes(("# café\n" + PAPER).encode("latin-1"))
    with pytest.raises(ConfigError) as ei:
        load_build(f)
    assert str(ei.value) == f"{f}: not UTF-8: byte 0xe9 at offset 5; save the file as UTF-8 text"


def test_build_utf16_named(tmp_path):
    f = tmp_path / "utf16.yaml"
    f.write_bytes(PAPER.encode("utf-16"))
    with pytest.raises(ConfigError, match="not UTF-8: byte 0x.. at offset 0 \\(a UTF-16 byte-order mark\\)"):
        load_build(f)


def test_build_binary_file_refused(tmp_path):
    f = tmp_path / "binary.yaml"
    f.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(ConfigError) as ei:
        load_build(f)
    assert "\n" not in str(ei.value) and "not UTF-8" in str(ei.value)


def test_build_control_character_refused(tmp_path):
    f = tmp_path / "nul.yaml"
    f.write_bytes(PAPER.encode().replace(b"name:", b"na\x00me:", 1))
    with pytest.raises(ConfigError, match="control characters cannot appear"):
        load_build(f)


def test_build_utf8_bom_accepted(tmp_path):
    f = tmp_path / "bom.yaml"
    f.write_bytes(b"\xef\xbb\xbf" + PAPER.encode())
    assert load_build(f).name == load_build("paper-n8").name


def test_build_alias_bomb_refused_short(tmp_path):
    levels = "".join(f"l{i + 1}: &l{i + 1} [{', '.join([f'*l{i}'] * 9)}]\n" for i in range(8))
    f = tmp_path / "bomb.yaml"
    f.write_text("l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + levels)
    t0 = time.monotonic()
    r = _amrd("check-config", str(f))
    assert time.monotonic() - t0 < 30
    assert r.returncode == 2 and len(r.stderr) < 300 and r.stdout == ""
    assert "alias *l0 is not allowed" in r.stderr and "line 2" in r.stderr


def test_build_duplicate_key_named(tmp_path):
    f = tmp_path / "dup.yaml"
    f.write_text(PAPER.replace("control:", "control:\n  dT: 2.0", 1).replace("  dT: 2.0", "  dT: 2.0\n  dT: 3.0", 1))
    with pytest.raises(ConfigError) as ei:
        load_build(f)
    msg = str(ei.value)
    line = PAPER.splitlines().index("control:") + 2  # 1-based line of the first dT
    assert f"duplicate key 'dT' (first at line {line})" in msg and f"line {line + 1}" in msg


def test_build_duplicate_top_level_section_named(tmp_path):
    f = tmp_path / "dup2.yaml"
    f.write_text(PAPER + "\nsafety:\n  pose_timeout_s: 5.0\n")
    with pytest.raises(ConfigError, match="duplicate key 'safety'"):
        load_build(f)


def test_build_node_ids_outside_protocol_range():
    d = doc()
    d["can"]["node_ids"] = list(range(1, d["geometry"]["n"])) + [fp.MAX_NODES + 1]
    msg = config_error(d)
    assert f"can.node_ids: got [{fp.MAX_NODES + 1}], expected ids in the protocol's range 1..{fp.MAX_NODES}" in msg
    d["can"]["node_ids"] = list(range(fp.MAX_NODES, fp.MAX_NODES - d["geometry"]["n"], -1))
    check_runnable(parse_build(d), "t.yaml")  # the protocol's highest ids are fine


def test_build_default_node_ids_beyond_protocol_range():
    d = doc()
    n = fp.MAX_NODES + 1
    d["geometry"]["n"] = n
    d["geometry"]["active_wheels"] = [{"axis": i + 1, "l_w": 0.05 * (-1) ** i} for i in range(n)]
    d["modes"]["reduced"] = None
    b = parse_build(d)  # a valid kinematic model (simulation, benchmarks) ...
    with pytest.raises(ConfigError, match=rf"default ids 1\.\.{n} \(geometry\.n\) exceed the protocol's 1\.\.{fp.MAX_NODES}"):
        check_runnable(b, "t.yaml")  # ... that cannot run on the bus


def test_build_selection_lead_not_below_dT():
    d = doc()
    d["realtime"]["selection_lead_s"] = d["control"]["dT"]
    msg = config_error(d, runnable=False)
    assert "realtime.selection_lead_s: got 1, expected < control.dT = 1" in msg


@pytest.mark.parametrize("name", ["", "a/b", "*", "**", "a$b", "a?", "a#b", "a b", "amr/*", "x" * 65, "é"])
def test_build_robot_name_special_chars_refused(name):
    d = doc()
    d["zenoh"]["robot"] = name
    msg = config_error(d, runnable=False)
    assert "zenoh.robot: got" in msg and "one chunk of the key expression" in msg


@pytest.mark.parametrize("name", ["amr1", "AMR_2", "lab-3.left", "x" * 64])
def test_build_robot_name_plain_accepted(name):
    d = doc()
    d["zenoh"]["robot"] = name
    assert parse_build(d).zenoh.robot == name


def test_build_zenoh_config_file_missing(tmp_path):
    d = doc()
    d["zenoh"]["config_file"] = str(tmp_path / "nope.json5")
    assert f"zenoh.config_file: '{tmp_path / 'nope.json5'}' does not exist" in config_error(d)
    d["zenoh"]["config_file"] = str(tmp_path)
    assert "is a directory" in config_error(d)
    (tmp_path / "z.json5").write_text("{}")
    d["zenoh"]["config_file"] = str(tmp_path / "z.json5")
    check_runnable(parse_build(d), "t.yaml")


def test_build_error_bounded_to_one_screen():
    d = doc()
    for i in range(50):
        d[f"junk{i}" + "j" * 500] = "v" * 10000
    lines = config_error(d, runnable=False).split("\n")
    assert len(lines) == MAX_PROBLEMS_SHOWN + 1 and lines[-1].endswith("and 40 more problems (fix these first)")
    assert max(len(x) for x in lines) <= MAX_LINE


def test_build_huge_file_refused(tmp_path):
    f = tmp_path / "big.yaml"
    f.write_text(PAPER + "#" * (2 << 20))
    with pytest.raises(ConfigError, match="larger than"):
        load_build(f)


def test_build_unknown_shipped_name_says_what_to_give():
    with pytest.raises(ConfigError, match="give a .yaml file or one of: dual-n8, paper-n8, snake-n8"):
        load_build("no-such-build")


# ============================================================ check-config and run agree

def _bad_builds(tmp_path):
    d = doc()
    out = {}
    for name, edit in {
        "lead": lambda x: x["realtime"].update(selection_lead_s=5.0),
        "node_ids": lambda x: x["can"].update(node_ids=list(range(9, 17))),
        "robot_star": lambda x: x["zenoh"].update(robot="*"),
        "config_file": lambda x: x["zenoh"].update(config_file=str(tmp_path / "missing.json5")),
        "bool_version": lambda x: x["geometry"].update(n=True),
    }.items():
        x = copy.deepcopy(d)
        edit(x)
        out[name] = write(tmp_path, f"{name}.yaml", x)
    (tmp_path / "latin1.yaml").write_bytes(("# café\n" + PAPER).encode("latin-1"))
    out["latin1"] = tmp_path / "latin1.yaml"
    return out


def _amrd(*args):
    """amrd's command line in this process (exit code, stdout, stderr as a subprocess would give them)."""
    return run_main(amrd_main, args)


def test_check_config_and_run_refuse_bad_builds_with_exit_2(tmp_path):
    for name, f in _bad_builds(tmp_path).items():
        c = _amrd("check-config", str(f))
        r = _amrd("run", "--config", str(f), "--can-interface", "virtual", "--max-seconds", "1")
        for what, p in (("check-config", c), ("run", r)):
            assert p.returncode == 2, (name, what, p.stderr)
            lines = p.stderr.strip().split("\n")
            assert len(lines) == 1 and "Traceback" not in p.stderr and str(f) in lines[0], (name, what, p.stderr)
        assert r.stderr.strip() == "amrd run: " + c.stderr.strip()  # the same words from both


def test_check_config_exit_2_in_process(tmp_path, capsys):
    f = _bad_builds(tmp_path)["node_ids"]
    assert amrd_main(["check-config", "paper-n8", str(f)]) == 2
    cap = capsys.readouterr()
    assert "paper-n8: ok" in cap.out and "can.node_ids" in cap.err
    assert amrd_main(["check-config", "paper-n8", "snake-n8", "dual-n8"]) == 0


def test_runnable_build_loads(tmp_path):
    d = doc()
    d["zenoh"]["robot"] = "lab-3.left"
    d["can"]["node_ids"] = list(range(fp.MAX_NODES, fp.MAX_NODES - d["geometry"]["n"], -1))
    b = load_runnable(write(tmp_path, "good.yaml", d))
    assert b.can.node_ids[0] == fp.MAX_NODES


def test_payload_decoder_made_once_keeps_the_parse_across_threads():
    """The module's one JSON decoder (no decoder built per sample): NaN / Infinity read as NaN and refused by the
    field checks, a duplicate key refused, nested objects checked too, and the pose and obstacle threads parsing at
    once get each their own document."""
    import threading

    with pytest.raises(pl.PayloadError, match=r"pose\.w"):
        pl.parse_pose(b'{"v":1,"w":[NaN,0,0]}')
    with pytest.raises(pl.PayloadError, match=r"pose\.w"):
        pl.parse_pose(b'{"v":1,"w":[Infinity,0,0]}')
    with pytest.raises(pl.PayloadError, match="field 'p' appears twice"):
        pl.parse_obstacles(b'{"v":1,"obstacles":[{"p":[1,2],"p":[3,4]}]}')
    bad = []

    def parse(i):
        for k in range(300):
            doc = pl.parse_pose(f'{{"v":1,"seq":{i * 1000 + k},"w":[{i},{k},0.5]}}'.encode())
            if doc["seq"] != i * 1000 + k or doc["w"] != [float(i), float(k), 0.5]:
                bad.append((i, k, doc))

    ts = [threading.Thread(target=parse, args=(i,)) for i in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(10.0)
    assert not bad and not any(t.is_alive() for t in ts)
