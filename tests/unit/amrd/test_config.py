"""Robot build files: every kind of mistake gives an error naming key path, value and expectation."""
import copy

import pytest
import yaml

from amrd.build.config import ConfigError, load_build, parse_build, shipped_builds
from amrd.cli.main import main as amrd_main


@pytest.fixture
def doc(paper):
    return copy.deepcopy(paper.raw)


def errors(doc):
    with pytest.raises(ConfigError) as ei:
        parse_build(doc, "test.yaml")
    return str(ei.value)


def test_shipped_builds_load():
    assert {"paper-n8", "snake-n8", "dual-n8"} <= set(shipped_builds())
    p = load_build("paper-n8")
    assert (p.n, p.n_w, p.l, p.r_w) == (8, 8, 0.088, 0.038)
    assert list(p.l_w) == [0.052, -0.052] * 4
    assert load_build("snake-n8").n_w == 0
    assert load_build("dual-n8").n_w == 16


def test_missing_key(doc):
    del doc["geometry"]["l"]
    msg = errors(doc)
    assert "geometry.l" in msg and "missing" in msg


def test_wrong_type(doc):
    doc["geometry"]["n"] = "eight"
    msg = errors(doc)
    assert "geometry.n" in msg and "'eight'" in msg and "integer" in msg


def test_out_of_range(doc):
    doc["geometry"]["r_w"] = -0.01
    msg = errors(doc)
    assert "geometry.r_w" in msg and "-0.01" in msg and ">=" in msg


def test_unknown_key(doc):
    doc["control"]["gain"] = 3
    msg = errors(doc)
    assert "control.gain" in msg and "unknown key" in msg


def test_inconsistent_layout_axis_beyond_n(doc):
    doc["geometry"]["active_wheels"][3]["axis"] = 9
    msg = errors(doc)
    assert "geometry.active_wheels[3].axis" in msg and "9" in msg and "1..8" in msg


def test_inconsistent_layout_three_wheels_on_an_axis(doc):
    doc["geometry"]["active_wheels"][1]["axis"] = 1
    doc["geometry"]["active_wheels"].insert(0, {"axis": 1, "l_w": 0.05})
    assert "at most 2" in errors(doc)


def test_inconsistent_segment_masses(doc):
    doc["mass"]["segment_kg"] = [0.3] * 5
    msg = errors(doc)
    assert "mass.segment_kg" in msg and "expected 8" in msg


def test_reduced_table_needs_all_grounded(doc):
    doc["modes"]["reduced"] = [[1, 2], [3, 4]]
    assert "all-grounded" in errors(doc)


def test_several_problems_reported_together(doc):
    doc["geometry"]["n"] = 0
    doc["limits"]["joint_rate"] = "fast"
    msg = errors(doc)
    assert "geometry.n" in msg and "limits.joint_rate" in msg


def test_yaml_syntax_error_names_line(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("name: x\ngeometry:\n  n: 8\n  l: [0.1\n  r_w: 0.03\n")
    with pytest.raises(ConfigError) as ei:
        load_build(f)
    assert "line" in str(ei.value) and "bad.yaml" in str(ei.value)


def test_nan_rejected(doc):
    doc["control"]["dT"] = float("nan")
    assert "control.dT" in errors(doc)


def test_check_config_cli(tmp_path, capsys, doc):
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(doc))
    assert amrd_main(["check-config", str(good)]) == 0
    doc["geometry"]["tread"] = "wide"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    assert amrd_main(["check-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "geometry.tread" in err and "'wide'" in err


def test_pitch_transition_time_in_the_shipped_builds_and_its_default(doc):
    for name in shipped_builds():
        assert load_build(name).pitch_transition_s == 0.15
    del doc["limits"]["pitch_transition_s"]
    assert parse_build(doc).pitch_transition_s == 0.15
    doc["limits"]["pitch_transition_s"] = 0.4
    assert parse_build(doc).pitch_transition_s == 0.4


@pytest.mark.parametrize("bad, expect", [(0.0, "> 0"), (-0.1, ">= 0.0"), (float("inf"), "finite"),
                                         (float("nan"), "finite"), ("fast", "a number")])
def test_pitch_transition_time_must_be_a_positive_finite_time(doc, bad, expect):
    doc["limits"]["pitch_transition_s"] = bad
    msg = errors(doc)
    assert "limits.pitch_transition_s" in msg and expect in msg
    assert "Traceback" not in msg and len(msg.splitlines()) == 1


def test_node_ids_and_wheel_slots_are_properties_of_the_build(doc):
    doc["geometry"]["n"] = 3
    doc["geometry"]["active_wheels"] = [{"axis": 1, "l_w": 0.05}, {"axis": 1, "l_w": -0.05}, {"axis": 3, "l_w": 0.05}]
    doc["mass"]["segment_kg"] = 0.2
    doc["modes"]["reduced"] = None
    doc["can"]["node_ids"] = None
    b = parse_build(doc)
    assert b.node_ids == (1, 2, 3)  # default 1..n
    assert b.wheels_on_axis == ((0, 1), (), (2,))
    assert b.wheel_slots == ((0, 0), (0, 1), (2, 0))  # wheel k -> (axis, slot)
    doc["can"]["node_ids"] = [7, 5, 9]
    assert parse_build(doc).node_ids == (7, 5, 9)


def test_build_reference_is_current_and_every_key_has_a_meaning():
    from pathlib import Path

    from amrd.build.reference import leaves, reference_markdown
    from amrd.build.config import SCHEMA

    assert [k for k, f in leaves(SCHEMA) if not f.doc] == []
    doc = Path(__file__).resolve().parents[3] / "docs" / "build-reference.md"
    assert doc.read_text() == reference_markdown(), "regenerate: python -m amrd.build.reference > docs/build-reference.md"


@pytest.mark.parametrize("lead", [0.0, 0.004, 0.0099])
def test_a_selection_lead_shorter_than_one_period_is_refused_in_one_line(lead):
    """No tick falls in [t_k - lead, t_k) when lead < 1 / rate_hz: the selection would never be submitted and
    the robot would never switch."""
    from amrd.build.config import ConfigError, load_build

    with pytest.raises(ConfigError) as e:
        load_build("paper-n8").with_changes(realtime={"selection_lead_s": lead})
    msg = str(e.value)
    assert "realtime.selection_lead_s: got" in msg and "expected >= one control period" in msg
    assert "\n" not in msg.strip()
