"""Scenario files: shipped ones load; errors name the key path."""
import pytest

from amrd.build.schema import ConfigError
from hil.run.scenario import load_scenario, parse_scenario, shipped_scenarios

pytestmark = pytest.mark.hil


def test_shipped_scenarios_load():
    names = shipped_scenarios()
    assert {"paper", "snake", "two-obstacles"} <= set(names)
    for n in names:
        sc = load_scenario(n)
        assert sc.duration_s > 0 and sc.build.n == 8


def test_paper_scenario_is_section_4():
    sc = load_scenario("paper")
    assert sc.trajectory == {"type": "paper"}
    assert sc.build.dT == 1.0 and list(sc.build.K) == [1.0, 1.0, 1.0]
    (o,) = sc.obstacles
    assert o.p0 == (-0.3, -0.1) and o.vel == (0.0, 0.01) and o.radius > 0
    assert 20 <= sc.duration_s <= 30
    assert load_scenario("snake").build.n_w == 0
    assert len(load_scenario("two-obstacles").obstacles) == 2


def _problems(doc):
    with pytest.raises(ConfigError) as e:
        parse_scenario(doc, "t.yaml")
    return dict(e.value.problems), str(e.value)


def test_errors_name_the_key_path():
    p, text = _problems({"name": "x", "mocap": {"rate_hz": "fast"}, "obstacles": [{"id": "a", "p0": [0]}],
                         "faults": [{"type": "meteor", "at_s": 1}], "bogus": 1})
    assert "mocap.rate_hz" in p and "obstacles[0].p0" in p and "faults[0].type" in p and "bogus" in p
    assert "t.yaml: mocap.rate_hz" in text


def test_cross_field_errors():
    p, _ = _problems({"name": "x", "initial": {"phi": [0.0, 0.0]},
                      "faults": [{"type": "silent_node", "at_s": 1, "node": 9},
                                 {"type": "pose_dropout", "at_s": 1}]})
    assert "initial.phi" in p and "faults[0].node" in p and "faults[1].duration_s" in p
    p, _ = _problems({"name": "x", "build": "no-such-build"})
    assert "build" in p
    p, _ = _problems({"name": "x", "build_overrides": {"control": {"rate_hz": -1}}})
    assert any(k.startswith("build_overrides") for k in p)


def test_unknown_scenario_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="paper"):
        load_scenario("nope")
