"""A small declarative validator for nested YAML documents.

Every error names the key path, the value found and what was expected. Used by
`amrd.config` (robot build files) and by the HIL scenario loader.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable


class ConfigError(ValueError):
    """One or more problems in a configuration document.

    `problems` is a list of (path, message) pairs; str() gives one line each.
    """

    def __init__(self, problems: list[tuple[str, str]], source: str = "<config>"):
        self.problems = problems
        self.source = source
        lines = [f"{source}: {p}: {m}" if p else f"{source}: {m}" for p, m in problems]
        super().__init__("\n".join(lines))


_MISSING = object()


@dataclass
class Field:
    """One leaf or subtree of a schema.

    kind: 'int' | 'float' | 'bool' | 'str' | 'list' | 'map' | 'any'
    For 'map', `fields` maps key -> Field; for 'list', `item` is the Field of each item.
    """

    kind: str
    default: Any = _MISSING
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    fields: dict[str, "Field"] | None = None
    item: "Field | None" = None
    length: int | None = None
    nullable: bool = False
    doc: str = ""
    check: Callable[[Any], str | None] | None = None

    @property
    def required(self) -> bool:
        return self.default is _MISSING


def F(kind, default=_MISSING, **kw) -> Field:
    return Field(kind, default, **kw)


def M(fields: dict[str, Field], default=_MISSING, **kw) -> Field:
    return Field("map", default, fields=fields, **kw)


def L(item: Field, default=_MISSING, **kw) -> Field:
    return Field("list", default, item=item, **kw)


def _tname(v) -> str:
    return "null" if v is None else type(v).__name__


def validate(doc: Any, schema: Field, path: str = "") -> tuple[Any, list[tuple[str, str]]]:
    """Validate `doc` against `schema`; returns (value with defaults filled, problems)."""
    problems: list[tuple[str, str]] = []
    value = _validate(doc, schema, path, problems)
    return value, problems


def _validate(v, f: Field, path: str, out: list) -> Any:
    where = path or "<root>"
    if v is None and f.nullable:
        return None
    k = f.kind
    if k == "map":
        if not isinstance(v, dict):
            out.append((where, f"got {_tname(v)} {v!r}, expected a mapping"))
            return None
        res = {}
        for key in v:
            if key not in f.fields:
                near = ", ".join(sorted(f.fields))
                out.append((_join(path, key), f"unknown key (value {v[key]!r}); expected one of: {near}"))
        for key, sub in f.fields.items():
            p = _join(path, key)
            if key in v:
                res[key] = _validate(v[key], sub, p, out)
            elif sub.required:
                out.append((p, f"missing required key ({sub.doc or sub.kind})"))
            else:
                d = sub.default
                if sub.kind == "map" and isinstance(d, dict):
                    d = _validate(d, sub, p, out)
                res[key] = d
        return res
    if k == "list":
        if not isinstance(v, (list, tuple)):
            out.append((where, f"got {_tname(v)} {v!r}, expected a list"))
            return None
        if f.length is not None and len(v) != f.length:
            out.append((where, f"got {len(v)} items, expected exactly {f.length}"))
        if f.min is not None and len(v) < f.min:
            out.append((where, f"got {len(v)} items, expected at least {int(f.min)}"))
        res = [_validate(x, f.item, f"{path}[{i}]", out) for i, x in enumerate(v)]
        return _post(res, f, where, out)
    if k == "any":
        return v
    if k == "bool":
        if not isinstance(v, bool):
            out.append((where, f"got {_tname(v)} {v!r}, expected true or false"))
            return None
        return v
    if k == "str":
        if not isinstance(v, str):
            out.append((where, f"got {_tname(v)} {v!r}, expected a string"))
            return None
        if f.choices is not None and v not in f.choices:
            out.append((where, f"got {v!r}, expected one of {', '.join(map(str, f.choices))}"))
            return None
        return _post(v, f, where, out)
    if k in ("int", "float"):
        ok = isinstance(v, int) and not isinstance(v, bool)
        if k == "float":
            ok = ok or isinstance(v, float)
        if not ok:
            out.append((where, f"got {_tname(v)} {v!r}, expected {'an integer' if k == 'int' else 'a number'}"))
            return None
        if k == "float":
            v = float(v)
            if not math.isfinite(v):
                out.append((where, f"got {v!r}, expected a finite number"))
                return None
        if f.min is not None and v < f.min:
            out.append((where, f"got {v!r}, expected >= {f.min}"))
            return None
        if f.max is not None and v > f.max:
            out.append((where, f"got {v!r}, expected <= {f.max}"))
            return None
        if f.choices is not None and v not in f.choices:
            out.append((where, f"got {v!r}, expected one of {f.choices}"))
            return None
        return _post(v, f, where, out)
    raise AssertionError(f"bad schema kind {k}")


def _post(v, f: Field, where: str, out: list):
    if f.check is not None and v is not None:
        msg = f.check(v)
        if msg:
            out.append((where, msg))
    return v


def _join(path: str, key) -> str:
    return f"{path}.{key}" if path else str(key)


def load_named_document(name_or_path, package: str, folder: str, what: str, shipped: list[str]) -> Any:
    """Parse a YAML document given by file path, or by the name of one shipped in `package/folder/NAME.yaml`.

    Errors (unreadable file, unknown name, YAML syntax) are ConfigErrors naming the file or name.
    Returns (document, source) where source names it in later errors.
    """
    from importlib import resources
    from pathlib import Path

    s = str(name_or_path)
    p = Path(s)
    if p.suffix in (".yaml", ".yml") or p.exists():
        try:
            text = p.read_text()
        except OSError as e:
            raise ConfigError([("", f"cannot read {what} file: {e.strerror}")], s) from None
        source = s
    else:
        f = resources.files(package) / folder / f"{s}.yaml"
        if not f.is_file():
            raise ConfigError([("", f"no shipped {what} named {s!r}; shipped: {', '.join(shipped)}")], s)
        text = f.read_text()
        source = f"{what} {s}"
    return load_yaml_text(text, source), source


def load_yaml_text(text: str, source: str) -> Any:
    """Parse YAML; a syntax error becomes a ConfigError naming line and column."""
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown position"
        raise ConfigError([("", f"YAML syntax error at {where}: {e.problem or e}")], source) from None
    except yaml.YAMLError as e:  # pragma: no cover - other YAML errors
        raise ConfigError([("", f"YAML error: {e}")], source) from None
