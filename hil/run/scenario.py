"""HIL scenarios: YAML files (`hil/scenarios/*.yaml`, selectable by name) validated with `amrd.build.schema`.

A scenario names a robot build, the initial state, the head trajectory sent to the daemon (its `trajectory`
command payload, verbatim), the obstacles (kinematic bodies of the plant, with a radius), the mocap
emulator's rate / latency / noise / dropouts, the plant's physical parameters, timed faults, and optional
pass criteria (`expect`). Unknown keys are errors; every error names its key path.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from amrd.build.config import Build, load_build
from amrd.sim.obstacle_paths import OBSTACLE, make_track, obstacle_problems
from amrd.build.schema import ConfigError, F, L, M, load_named_document, validate

from hil.world.mocap import MocapParams
from hil.world.plant import ObstacleSpec, PlantParams
from hil.world.plant_params import SCHEMA as PLANT_SCHEMA
from hil.world.plant_params import plant_params
from amrd.payloads import CommandLimits, PayloadError, validate_command
from amrd.trajectory_file import load_trajectory_csv

FAULT_TYPES = ("pose_dropout", "pose_delay", "can_loss", "silent_node", "bus_errors", "estop", "obstacle_jump")

_FAULT = M({
    "type": F("str", choices=FAULT_TYPES, doc="fault kind"),
    "at_s": F("float", min=0.0, max=1e6, doc="start time [s] from the start of motion"),
    "duration_s": F("float", 0.0, min=0.0, max=1e6, doc="how long (dropouts, delays, loss)"),
    "delay_s": F("float", 0.0, min=0.0, max=10.0, doc="pose_delay: extra latency [s]"),
    "p": F("float", 1.0, min=0.0, max=1.0, doc="can_loss: probability that a frame is lost"),
    "direction": F("str", "both", choices=("rx", "tx", "both"), doc="can_loss: host->node (rx), node->host (tx)"),
    "node": F("int", 1, min=1, max=32, doc="silent_node: segment (1-based)"),
    "count": F("int", 10, min=1, max=100000, doc="bus_errors: number of error frames"),
    "bus_off": F("bool", False, doc="bus_errors: the error frames report bus-off"),
    "source": F("str", "command", choices=("command", "bus"),
                doc="estop: the daemon's estop command, or an EStop frame from a bus e-stop button"),
    "obstacle": F("str", None, nullable=True, doc="obstacle_jump: obstacle id (default: the first)"),
    "dp": L(F("float", min=-100.0, max=100.0), [0.0, 0.3], length=2, doc="obstacle_jump: displacement [m]"),
    "measured_only": F("bool", False, doc="obstacle_jump: only the mocap data jumps (a mis-identification)"),
})

SCHEMA = M({
    "name": F("str"),
    "description": F("str", ""),
    "build": F("str", "paper-n8", doc="shipped build name or build file path"),
    "build_overrides": F("any", None, nullable=True, doc="sections merged into the build (re-validated)"),
    "duration_s": F("float", 25.0, min=0.01, max=1e6),
    "controller": F("str", None, nullable=True, choices=("smooth", "previous")),
    "seed": F("int", 0, min=0, max=2**31 - 1),
    "initial": M({
        "w": L(F("float", min=-1e4, max=1e4), [0.0, 0.0, math.pi], length=3),
        "phi": L(F("float", min=-3.2, max=3.2), None, nullable=True, doc="n joint angles; null = straight"),
    }, {}),
    "trajectory": F("any", {"type": "paper"}, doc="payload of the daemon's trajectory command; a path or "
                    "waypoints trajectory may name a CSV `file` (relative to the scenario) instead of `points`"),
    "reference": F("any", None, nullable=True, doc="w_d for the HIL's own head-error metric: a trajectory "
                   "document like `trajectory` (null: the trajectory itself)"),
    "obstacles": L(OBSTACLE, []),
    "mocap": M({
        "rate_hz": F("float", 100.0, min=0.1, max=2000.0),
        "latency_s": F("float", 0.0, min=0.0, max=10.0),
        "latency_jitter_s": F("float", 0.0, min=0.0, max=1.0, doc="std of a half-normal extra latency [s]"),
        "noise_xy_m": F("float", 0.0, min=0.0, max=1.0),
        "noise_theta_rad": F("float", 0.0, min=0.0, max=1.0),
        "dropout": F("float", 0.0, min=0.0, max=1.0, doc="probability that a dropout starts at a sample"),
        "dropout_frames": F("float", 1.0, min=1.0, max=1e4, doc="mean length of a dropout [samples]"),
        "obstacle_noise_m": F("float", 0.0, min=0.0, max=1.0),
        "clock_offset_s": F("float", 0.0, min=-86400.0, max=86400.0,
                            doc="the mocap host's clock ahead (> 0) or behind (< 0) the robot's: added to every "
                                "stamp [s]"),
    }, {}),
    "plant": PLANT_SCHEMA,
    "faults": L(_FAULT, []),
    "soak": M({"repeat_s": F("float", None, nullable=True, min=1.0, max=1e6,
                             doc="obstacle pass period in a soak (default: duration_s)")}, {}),
    "expect": M({
        "collisions": F("int", None, nullable=True, min=0),
        "head_error_max_m": F("float", None, nullable=True, min=0.0),
        "stability_violations": F("int", None, nullable=True, min=0),
    }, {}),
})


@dataclass
class Fault:
    type: str
    at_s: float
    duration_s: float = 0.0
    delay_s: float = 0.0
    p: float = 1.0
    direction: str = "both"
    node: int = 1
    count: int = 10
    bus_off: bool = False
    source: str = "command"
    obstacle: str | None = None
    dp: tuple = (0.0, 0.3)
    measured_only: bool = False


@dataclass
class Scenario:
    name: str
    description: str
    build: Build
    duration_s: float
    controller: str
    seed: int
    w0: tuple
    phi0: tuple | None
    trajectory: dict
    reference: dict
    obstacles: list[ObstacleSpec]
    mocap: MocapParams
    plant: PlantParams
    faults: list[Fault] = field(default_factory=list)
    soak_repeat_s: float | None = None
    expect: dict = field(default_factory=dict)
    source: str = ""
    raw: dict = field(default_factory=dict, repr=False)


def shipped_scenarios() -> list[str]:
    d = resources.files("hil") / "scenarios"
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".yaml"))


def parse_scenario(doc, source: str = "<scenario>", build: Build | str | None = None) -> Scenario:
    """Validate a parsed document; `build` (a Build or a name/path) overrides the scenario's build."""
    v, problems = validate(doc, SCHEMA)
    if problems:
        raise ConfigError(problems, source)
    try:
        b = build if isinstance(build, Build) else load_build(build or v["build"])
    except ConfigError as e:
        raise ConfigError([("build", p if not m else f"{p}: {m}" if p else m) for p, m in e.problems], source) from None
    if v["build_overrides"] is not None:
        if not isinstance(v["build_overrides"], dict):
            raise ConfigError([("build_overrides", f"got {v['build_overrides']!r}, expected a mapping of build sections")],
                              source)
        try:
            b = b.with_changes(**v["build_overrides"])
        except ConfigError as e:
            raise ConfigError([(f"build_overrides.{p}" if p else "build_overrides", m) for p, m in e.problems],
                              source) from None
    phi = v["initial"]["phi"]
    if phi is not None and len(phi) != b.n:
        problems.append(("initial.phi", f"got {len(phi)} angles, expected {b.n} (the build's geometry.n)"))
    ids = [o["id"] for o in v["obstacles"]]
    if len(set(ids)) != len(ids):
        problems.append(("obstacles", f"ids {ids} must be unique"))
    for i, o in enumerate(v["obstacles"]):
        problems += obstacle_problems(o, f"obstacles[{i}]")
    trajectory = reference = None
    try:
        trajectory = trajectory_document(v["trajectory"], b, source, "trajectory")
        reference = trajectory if v["reference"] is None else trajectory_document(v["reference"], b, source, "reference")
    except ConfigError as e:
        problems += e.problems
    for i, f in enumerate(v["faults"]):
        if f["type"] == "silent_node" and f["node"] > b.n:
            problems.append((f"faults[{i}].node", f"got {f['node']}, expected a segment 1..{b.n}"))
        if f["type"] == "obstacle_jump":
            if not ids:
                problems.append((f"faults[{i}]", "obstacle_jump needs an obstacle in 'obstacles'"))
            elif f["obstacle"] is not None and f["obstacle"] not in ids:
                problems.append((f"faults[{i}].obstacle", f"got {f['obstacle']!r}, expected one of {ids}"))
        if f["type"] in ("pose_dropout", "pose_delay", "can_loss") and f["duration_s"] <= 0:
            problems.append((f"faults[{i}].duration_s", f"a {f['type']} needs duration_s > 0"))
    if problems:
        raise ConfigError(problems, source)
    return Scenario(
        name=v["name"], description=v["description"], build=b, duration_s=v["duration_s"],
        controller=v["controller"] or b.controller, seed=v["seed"], w0=tuple(v["initial"]["w"]),
        phi0=tuple(phi) if phi is not None else None, trajectory=trajectory, reference=reference,
        obstacles=[_obstacle_spec(o, v["seed"], v["duration_s"]) for o in v["obstacles"]],
        mocap=MocapParams(**v["mocap"]), plant=plant_params(v["plant"]),
        faults=[Fault(**{**f, "dp": tuple(f["dp"])}) for f in v["faults"]],
        soak_repeat_s=v["soak"]["repeat_s"], expect=v["expect"], source=source, raw=v,
    )


def _obstacle_spec(o: dict, seed: int, duration_s: float) -> ObstacleSpec:
    """The plant's obstacle: constant velocity, or following its Track (path, operator; seeded by the run)."""
    if o["p0"] is not None:
        return ObstacleSpec(o["id"], tuple(o["p0"]), tuple(o["vel"]), o["radius"], o["t0"])
    tr = make_track(o, seed, horizon_s=duration_s + 60.0)
    return ObstacleSpec(o["id"], tuple(float(x) for x in tr.at(0.0)[0]), (0.0, 0.0), o["radius"], 0.0, track=tr)


def trajectory_document(doc, build: Build, source: str, key: str) -> dict:
    """A scenario's `trajectory` / `reference`: the daemon's command document, validated as the daemon
    validates it (limits from the build); {"type": "path"|"waypoints", "file": CSV, ...} reads the points
    from the CSV file (amrd.trajectory_file), relative to the scenario file."""

    if not isinstance(doc, dict) or not isinstance(doc.get("type"), str):
        raise ConfigError([(key, f"got {doc!r:.60}, expected a mapping with a 'type' string")], source)
    speed_max = build.wheel_rate_max * build.r_w
    if "file" in doc:
        extra = set(doc) - {"type", "file", "speed", "frame"}
        if extra:
            raise ConfigError([(key, f"unknown key(s) {sorted(extra)} beside 'file'; expected type, file, speed, frame")],
                              source)
        f = Path(str(doc["file"]))
        if not f.is_absolute() and Path(source).exists():
            f = Path(source).parent / f
        try:
            out = load_trajectory_csv(f, speed=doc.get("speed"), frame=doc.get("frame", "world"), speed_max=speed_max,
                                      speed_from="trajectory.speed in the scenario")
        except ConfigError as e:
            raise ConfigError([(f"{key}.file", f"{e.source}: {m}" if not p else f"{e.source}: {p}: {m}")
                               for p, m in e.problems], source) from None
        if out["type"] != doc["type"]:
            raise ConfigError([(f"{key}.type", f"{doc['type']!r}, but {f} holds {out['type']}")], source)
        return out
    try:
        return validate_command("trajectory", doc, CommandLimits(speed_max=speed_max, radius_min=2.0 * build.l))
    except PayloadError as e:
        raise ConfigError([(key, str(e).replace("cmd/trajectory", key))], source) from None


def load_scenario(name_or_path: str | Path = "paper", build: Build | str | None = None) -> Scenario:
    """By shipped name ('paper', 'snake', 'two-obstacles') or by file path."""
    doc, source = load_named_document(name_or_path, "hil", "scenarios", "scenario", shipped_scenarios())
    return parse_scenario(doc, source, build=build)
