"""Typed, read-only views of a build file's sections, generated from the build schema (one source of truth).

    build.safety.pose_timeout_s        # float, validated by the schema, default filled
    build.selection.practicality.max_lifted

Each map section of `amrd.build.config.SCHEMA` becomes a frozen dataclass (`SafetySection`, ...) whose fields
are the schema's keys with the Python type of their kind (float, int, bool, str, tuple for lists, a
nested section for maps). A key the schema does not know is an AttributeError at the point of use,
not a KeyError deep in a dictionary.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from amrd.build.schema import Field

_TYPES = {"int": int, "float": float, "bool": bool, "str": str, "list": tuple, "any": object}


def _camel(name: str) -> str:
    return "".join(p.capitalize() for p in name.split("_"))


def section_type(name: str, f: Field) -> type:
    """The frozen dataclass of the map field `f` (nested maps become nested section types)."""
    fields = []
    for key, sub in f.fields.items():
        if sub.kind == "map" and sub.fields:
            typ = section_type(f"{name}_{key}", sub)
        else:
            typ = _TYPES.get(sub.kind, object)
            if sub.nullable:
                typ = typ | None
        fields.append((key, typ))
    cls = dataclasses.make_dataclass(f"{_camel(name)}Section", fields, frozen=True)
    cls.__module__ = __name__
    cls.__doc__ = f"The `{name}` section of a build file (fields from amrd.build.config.SCHEMA)."
    globals()[cls.__name__] = cls  # importable by name: instances pickle (the selection worker process)
    return cls


def _freeze(v: Any) -> Any:
    if isinstance(v, list):
        return tuple(_freeze(x) for x in v)
    if isinstance(v, dict):
        return {k: _freeze(x) for k, x in v.items()}
    return v


def view(cls: type, f: Field, value: dict) -> Any:
    """An instance of section type `cls` (from `section_type(.., f)`) holding the validated `value`."""
    kw = {}
    for fld in dataclasses.fields(cls):
        sub = f.fields[fld.name]
        v = value.get(fld.name)
        if sub.kind == "map" and sub.fields and isinstance(v, dict):
            v = view(fld.type, sub, v)
        else:
            v = _freeze(v)
        kw[fld.name] = v
    return cls(**kw)
