"""Property tests of the input validators (type-confused input and malformed build files).

Over the pose/obstacle parsers, the command validator and the build loader: any input gives either a
valid value or the module's own error (PayloadError / ConfigError) with short lines, never another
exception; a bool where a number is expected is always refused (True == 1 in Python).
"""
from __future__ import annotations

import copy
import json
import math
from importlib import resources

import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from amrd import payloads as pl
from amrd.cli.check import check_runnable
from amrd.build.config import Build, ConfigError, load_build, parse_build, shipped_builds
from amrd.build.schema import MAX_LINE as CONFIG_LINE, MAX_PROBLEMS_SHOWN, decode_utf8, load_yaml_text

BOUNDED = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MAX_LINE = 300
LIMITS = pl.CommandLimits(speed_max=0.4, radius_min=0.16)

scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=80),
)
json_values = st.recursive(scalars, lambda kids: st.one_of(st.lists(kids, max_size=6),
                                                           st.dictionaries(st.text(max_size=12), kids, max_size=6)),
                           max_leaves=30)
numbers = st.one_of(st.integers(min_value=-(2**64), max_value=2**64), st.floats(allow_nan=True, allow_infinity=True))
bools = st.booleans()


def one_line_payload_error(e: pl.PayloadError) -> None:
    msg = str(e)
    assert "\n" not in msg and 0 < len(msg) < MAX_LINE, msg


def short_config_error(e: ConfigError) -> None:
    lines = str(e).split("\n")
    assert 1 <= len(lines) <= MAX_PROBLEMS_SHOWN + 1, len(lines)
    assert all(0 < len(x) <= CONFIG_LINE for x in lines), max(lines, key=len)


def encode(doc) -> bytes:
    return json.dumps(doc, allow_nan=True).encode()


def is_finite_float(x) -> bool:
    return type(x) is float and math.isfinite(x)


# ------------------------------------------------------------------ pose / obstacles

pose_docs = st.fixed_dictionaries(
    {},
    optional={"v": st.one_of(st.just(1), st.just(True), st.just(1.0), json_values),
              "seq": st.one_of(st.integers(min_value=-5, max_value=2**64), numbers, json_values),
              "stamp": st.one_of(numbers, json_values),
              "w": st.one_of(st.lists(st.one_of(numbers, scalars), min_size=0, max_size=4), json_values),
              "extra": json_values},
)


def check_pose(data) -> None:
    try:
        p = pl.parse_pose(data)
    except pl.PayloadError as e:
        one_line_payload_error(e)
        return
    assert pl.is_integer(p["seq"]) and p["seq"] >= 0
    assert is_finite_float(p["stamp"])
    assert len(p["w"]) == 3 and all(is_finite_float(x) for x in p["w"])


@BOUNDED
@given(pose_docs)
def test_pose_parser_any_document(doc):
    check_pose(encode(doc))


@BOUNDED
@given(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode)))
def test_pose_parser_any_bytes(data):
    check_pose(data)


@BOUNDED
@given(st.sampled_from(["v", "seq", "stamp", "w0", "w1", "w2"]), bools,
       st.lists(st.floats(-100, 100), min_size=3, max_size=3), st.integers(0, 2**40))
def test_pose_bool_for_a_number_always_refused(field, b, w, seq):
    doc = {"v": 1, "seq": seq, "stamp": 12.5, "w": list(w)}
    pl.parse_pose(encode(doc))  # the valid document parses
    if field.startswith("w"):
        doc["w"][int(field[1])] = b
    else:
        doc[field] = b
    with pytest.raises(pl.PayloadError) as ei:
        pl.parse_pose(encode(doc))
    one_line_payload_error(ei.value)


obstacle_items = st.one_of(
    st.fixed_dictionaries({}, optional={"id": st.one_of(st.text(max_size=70), json_values),
                                        "p": st.one_of(st.lists(st.one_of(numbers, scalars), max_size=3), json_values),
                                        "vel": st.one_of(st.lists(numbers, max_size=3), json_values),
                                        "x": json_values}),
    json_values,
)
obstacle_docs = st.fixed_dictionaries(
    {},
    optional={"v": st.one_of(st.just(1), st.just(True), st.just(1.0), json_values),
              "seq": st.one_of(st.integers(0, 2**64), json_values), "stamp": st.one_of(numbers, json_values),
              "obstacles": st.one_of(st.lists(obstacle_items, max_size=40), json_values)},
)


@BOUNDED
@given(obstacle_docs)
def test_obstacle_parser_any_document(doc):
    try:
        o = pl.parse_obstacles(encode(doc))
    except pl.PayloadError as e:
        one_line_payload_error(e)
        return
    assert len(o["obstacles"]) <= pl.MAX_OBSTACLES
    for ob in o["obstacles"]:
        assert isinstance(ob["id"], str)
        assert all(is_finite_float(x) for x in ob["p"])
        assert ob["vel"] is None or all(is_finite_float(x) for x in ob["vel"])


@BOUNDED
@given(st.sampled_from(["v", "seq", "stamp", "p", "vel"]), bools)
def test_obstacles_bool_for_a_number_always_refused(field, b):
    doc = {"v": 1, "seq": 3, "stamp": 1.0, "obstacles": [{"id": "a", "p": [0.1, 0.2], "vel": [0.0, 0.0]}]}
    pl.parse_obstacles(encode(doc))
    if field in ("p", "vel"):
        doc["obstacles"][0][field][1] = b
    else:
        doc[field] = b
    with pytest.raises(pl.PayloadError):
        pl.parse_obstacles(encode(doc))


# ------------------------------------------------------------------ commands

verbs = st.one_of(st.sampled_from(pl.COMMAND_VERBS), st.text(max_size=80))
command_docs = st.fixed_dictionaries(
    {},
    optional={"v": st.one_of(st.just(1), st.just(True), st.just(1.0), json_values),
              "type": st.one_of(st.sampled_from(pl.TRAJECTORY_TYPES), json_values),
              "speed": st.one_of(st.floats(-1, 1), numbers, json_values),
              "radius": st.one_of(st.floats(-2, 2), numbers, json_values),
              "x": json_values},
)


@BOUNDED
@given(verbs, st.one_of(command_docs.map(encode), st.binary(max_size=200)))
def test_command_validator_any_request(verb, body):
    try:
        args = pl.parse_command(verb, body, LIMITS)
    except pl.PayloadError as e:
        one_line_payload_error(e)
        return
    assert verb in pl.COMMAND_VERBS
    if verb != "trajectory":
        assert args == {}
        return
    assert args["type"] in pl.TRAJECTORY_TYPES
    if "speed" in args:
        assert is_finite_float(args["speed"]) and abs(args["speed"]) <= LIMITS.speed_max
    if "radius" in args:
        assert LIMITS.radius_min <= abs(args["radius"]) <= pl.MAX_RADIUS_M


@BOUNDED
@given(st.sampled_from(pl.COMMAND_VERBS), st.sampled_from(["v", "speed", "radius"]), bools)
def test_command_bool_for_a_number_always_refused(verb, field, b):
    doc = {"v": 1}
    if verb == "trajectory":
        doc.update(type="arc", speed=0.1, radius=1.0)
    if verb == "jog":
        doc.update(joint=1, rate=0.1)
    pl.validate_command(verb, dict(doc), LIMITS)
    if field != "v" and verb != "trajectory":
        field = "v"
    doc[field] = b
    with pytest.raises(pl.PayloadError) as ei:
        pl.validate_command(verb, doc, LIMITS)
    one_line_payload_error(ei.value)


# ------------------------------------------------------------------ build files

SHIPPED = {name: load_build(name).raw for name in shipped_builds()}


def leaf_paths(doc, prefix=()):
    """Every (path tuple) of doc's mappings and lists, leaves included."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += leaf_paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += leaf_paths(v, prefix + (i,))
    return out


def get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def check_build_doc(doc) -> None:
    try:
        b = parse_build(doc, source="mutated.yaml")
    except ConfigError as e:
        short_config_error(e)
        return
    assert isinstance(b, Build)
    try:
        check_runnable(b, "mutated.yaml")
    except ConfigError as e:
        short_config_error(e)


@BOUNDED
@given(st.sampled_from(sorted(SHIPPED)), st.data())
def test_build_mutated_shipped_document(name, data):
    doc = copy.deepcopy(SHIPPED[name])
    paths = leaf_paths(doc)[1:]
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        try:
            parent = get(doc, path[:-1])
            parent[path[-1]]
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed or replaced this branch
        action = data.draw(st.sampled_from(["replace", "delete", "add"]))
        if action == "replace":
            parent[path[-1]] = data.draw(json_values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[data.draw(st.text(max_size=20))] = data.draw(json_values)
    check_build_doc(doc)


@BOUNDED
@given(st.sampled_from(sorted(SHIPPED)), st.data())
def test_build_bool_for_a_number_always_refused(name, data):
    doc = copy.deepcopy(SHIPPED[name])
    numeric = [p for p in leaf_paths(doc)[1:] if pl.is_number(get(doc, p))]
    path = data.draw(st.sampled_from(numeric))
    get(doc, path[:-1])[path[-1]] = data.draw(bools)
    with pytest.raises(ConfigError) as ei:
        parse_build(doc)
    short_config_error(ei.value)


@BOUNDED
@given(st.sampled_from(sorted(SHIPPED)), st.data())
def test_build_float_for_an_integer_always_refused(name, data):
    doc = copy.deepcopy(SHIPPED[name])
    ints = [p for p in leaf_paths(doc)[1:] if pl.is_integer(get(doc, p))
            and p[:2] not in (("mass", "segment_kg"),)]  # a mass (kind 'any') may be written 3 or 3.0
    # ints that are float fields written without a decimal point take a float too: only int-kind fields
    ints = [p for p in ints if _kind(p) == "int"]
    assume(ints)
    path = data.draw(st.sampled_from(ints))
    v = get(doc, path)
    get(doc, path[:-1])[path[-1]] = float(v)
    with pytest.raises(ConfigError, match="expected an integer"):
        parse_build(doc)


def _kind(path) -> str:
    from amrd.build.config import SCHEMA

    f = SCHEMA
    for k in path:
        f = f.item if f.kind == "list" else f.fields.get(k) if f.fields else None
        if f is None:
            return "?"
    return f.kind


shipped_text = {name: (resources.files("amrd.build") / "builds" / f"{name}.yaml").read_bytes() for name in shipped_builds()}


def check_build_bytes(data: bytes) -> None:
    try:
        doc = load_yaml_text(decode_utf8(data, "fuzz.yaml"), "fuzz.yaml")
    except ConfigError as e:
        short_config_error(e)
        return
    check_build_doc(doc)


@BOUNDED
@given(st.sampled_from(sorted(shipped_text)), st.data())
def test_build_loader_mutated_shipped_bytes(name, data):
    b = bytearray(shipped_text[name])
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(b) - 1))
        op = data.draw(st.sampled_from(["set", "insert", "delete"]))
        chunk = data.draw(st.one_of(st.binary(min_size=1, max_size=8),
                                    st.sampled_from([b"&a ", b"*a", b": ", b"\n", b"[", b"{", b"!!binary ", b"- ",
                                                     b"true", b"1.0", b"\t", b"\x00", b"\xef\xbb\xbf"])))
        if op == "set":
            b[i:i + len(chunk)] = chunk
        elif op == "insert":
            b[i:i] = chunk
        else:
            del b[i:i + len(chunk)]
    check_build_bytes(bytes(b))


@BOUNDED
@given(st.one_of(json_values.map(lambda v: yaml.safe_dump(v).encode()), st.text(max_size=400).map(str.encode),
                 st.binary(max_size=400)))
def test_build_loader_arbitrary_documents(data):
    check_build_bytes(data)
