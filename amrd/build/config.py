"""Robot build files: YAML -> validated, typed `Build`.

One YAML file per robot build. Axes are numbered 1..n from the head in the file (as in the
paper); in code every index is 0-based. Unknown keys are errors. Every error names the key
path, the value and what was expected (`ConfigError`).

Shipped builds live in `amrd/build/builds/*.yaml` and are selectable by name (`load_build("paper-n8")`).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from amrd.build.checks import cross_problems
from amrd.build.sections import section_type, view
from amrd.build.schema import ConfigError, load_named_document, validate
from amrd.build.fields import SCHEMA, TRACE_SUFFIXES  # noqa: F401  (part of this module's names)

__all__ = ["Build", "ConfigError", "load_build", "parse_build", "shipped_builds", "SCHEMA"]


def _section(name: str):
    """A cached property of Build: the typed view of section `name` (amrd.build.sections), built on first use."""
    cls = section_type(name, SCHEMA.fields[name])

    def get(self):
        return view(cls, SCHEMA.fields[name], self.raw[name])

    get.__doc__ = f"The `{name}` section, typed ({cls.__name__})."
    prop = cached_property(get)
    prop.__set_name__(None, name)
    return prop


@dataclass(frozen=True, eq=False)
class Build:
    """A validated robot build. Arrays are float64 / bool numpy, indices 0-based.

    Shapes: n axes, n_w active wheels.
      wheel_axis (n_w,) int    j_k
      l_w        (n_w,)        l_wk
      seg_mass   (n,)
    """

    name: str
    n: int
    l: float
    r_w: float
    tread: float
    wheel_axis: np.ndarray
    l_w: np.ndarray
    head_mass: float
    seg_mass: np.ndarray
    cog_offset: float
    joint_rate_max: float
    wheel_rate_max: float
    joint_angle_max: float
    pitch_transition_s: float  # lift / lower time of an axis (limits.pitch_transition_s)
    rate_hz: float
    dT: float
    K: np.ndarray
    controller: str
    kappa_shape: str
    kappa_c: float
    mode_table: str
    reduced_modes: tuple[tuple[int, ...], ...]  # 0-based lifted-axis sets
    raw: dict = field(repr=False)

    @property
    def n_w(self) -> int:
        return int(self.wheel_axis.shape[0])

    @property
    def m(self) -> int:
        """Number of constraint rows / inputs, n + n_w."""
        return self.n + self.n_w

    @cached_property
    def node_ids(self) -> tuple[int, ...]:
        """CAN node id of each segment i (axis i's node): `can.node_ids`, default 1..n."""
        ids = self.raw["can"]["node_ids"]
        return tuple(ids) if ids else tuple(range(1, self.n + 1))

    @cached_property
    def wheels_on_axis(self) -> tuple[tuple[int, ...], ...]:
        """For each axis i, the active wheels k on it in slot order: slot 0 is the first of them in the file."""
        ks: list[list[int]] = [[] for _ in range(self.n)]
        for k, j in enumerate(self.wheel_axis):
            ks[int(j)].append(k)
        return tuple(tuple(x) for x in ks)

    @cached_property
    def wheel_slots(self) -> tuple[tuple[int, int], ...]:
        """For each active wheel k, (axis j_k, slot of k on that axis' node)."""
        on = self.wheels_on_axis
        return tuple((int(j), on[int(j)].index(k)) for k, j in enumerate(self.wheel_axis))

    def __getstate__(self):
        """Pickled without the cached views (rebuilt on first use): the selection worker gets a Build."""
        return {k: v for k, v in self.__dict__.items() if k not in _CACHED}

    # typed, read-only views of the sections (amrd.build.sections): build.safety.pose_timeout_s, ...
    control = _section("control")
    selection = _section("selection")
    stability = _section("stability")
    safety = _section("safety")
    can = _section("can")
    zenoh = _section("zenoh")
    realtime = _section("realtime")

    def section(self, name: str) -> dict:
        """A validated section of the file (defaults filled), e.g. build.section('can')."""
        return self.raw[name]

    def with_changes(self, **sections) -> "Build":
        """A copy with sections of the raw document replaced or updated (re-validated)."""
        doc = copy.deepcopy(self.raw)
        for k, v in sections.items():
            if isinstance(v, dict) and isinstance(doc.get(k), dict):
                doc[k] = {**doc[k], **v}
            else:
                doc[k] = v
        return parse_build(doc, source=f"{self.name} (modified)")



_CACHED = tuple(k for k, v in vars(Build).items() if isinstance(v, cached_property))

def parse_build(doc: Any, source: str = "<build>") -> Build:
    """Validate a parsed YAML document and build a `Build`; raises ConfigError listing every problem."""
    v, problems = validate(doc, SCHEMA)
    if problems:
        raise ConfigError(problems, source)
    g = v["geometry"]
    n = g["n"]
    problems, seg, reduced = cross_problems(v)
    if problems:
        raise ConfigError(problems, source)
    c = v["control"]
    return Build(
        name=v["name"],
        n=n,
        l=g["l"],
        r_w=g["r_w"],
        tread=g["tread"],
        wheel_axis=np.asarray([w["axis"] - 1 for w in g["active_wheels"]], dtype=int),
        l_w=np.asarray([w["l_w"] for w in g["active_wheels"]], dtype=float),
        head_mass=v["mass"]["head_kg"],
        seg_mass=seg,
        cog_offset=v["mass"]["cog_offset_m"],
        joint_rate_max=v["limits"]["joint_rate"],
        wheel_rate_max=v["limits"]["wheel_rate"],
        joint_angle_max=v["limits"]["joint_angle"],
        pitch_transition_s=v["limits"]["pitch_transition_s"],
        rate_hz=c["rate_hz"],
        dT=c["dT"],
        K=np.asarray(c["K"], dtype=float),
        controller=c["controller"],
        kappa_shape=c["kappa"]["shape"],
        kappa_c=c["kappa"]["c"],
        mode_table=v["modes"]["table"],
        reduced_modes=reduced,
        raw=v,
    )


def shipped_builds() -> list[str]:
    """Names of the builds shipped as package data."""
    d = resources.files("amrd.build") / "builds"
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".yaml"))


def load_build(name_or_path: str | Path) -> Build:
    """Load a build by shipped name (e.g. 'paper-n8') or by file path."""
    doc, source = load_named_document(name_or_path, "amrd.build", "builds", "build", shipped_builds())
    return parse_build(doc, source)


def as_dict(build: Build) -> dict:
    """The validated document (defaults filled), for `status`/`config` replies."""
    return copy.deepcopy(build.raw)
