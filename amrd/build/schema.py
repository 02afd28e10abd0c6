"""A small declarative validator for nested YAML documents.

Every error names the key path, the value found and what was expected. Used by
`amrd.build.config` (robot build files) and by the HIL scenario loader.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Callable


MAX_PROBLEMS_SHOWN = 10  # str(ConfigError) lists this many problems, then "and N more"
MAX_LINE = 400  # characters of one problem line (a long file path named in full)
MAX_VALUE = 60  # characters of a value quoted in a message
MAX_FILE_BYTES = 1 << 20  # a build or scenario file is a few kB


class ConfigError(ValueError):
    """One or more problems in a configuration document.

    `problems` is a list of (path, message) pairs; str() gives one line each, each line at most
    MAX_LINE characters, at most MAX_PROBLEMS_SHOWN lines and a last "and N more" (one screen).
    """

    def __init__(self, problems: list[tuple[str, str]], source: str = "<config>"):
        self.problems = problems
        self.source = source
        src = _cut(str(source), 240)
        lines = [_cut(f"{src}: {p}: {m}" if p else f"{src}: {m}", MAX_LINE) for p, m in problems[:MAX_PROBLEMS_SHOWN]]
        if len(problems) > MAX_PROBLEMS_SHOWN:
            lines.append(f"{src}: and {len(problems) - MAX_PROBLEMS_SHOWN} more problems (fix these first)")
        super().__init__("\n".join(lines))


def _cut(text: str, limit: int) -> str:
    """One line of at most `limit` characters."""
    text = text.replace("\n", "\\n").replace("\r", "\\r")
    return text if len(text) <= limit else text[: limit - 3] + "..."


def short(v: Any, limit: int = MAX_VALUE) -> str:
    """repr(v) cut to `limit` characters (for quoting a value in an error message)."""
    try:
        r = repr(v)
    except (ValueError, RecursionError):  # a huge int or a deeply nested value
        r = f"<{_tname(v)}>"
    return r if len(r) <= limit else r[: limit - 3] + "..."


def is_integer(v: Any) -> bool:
    """An int and not a bool (True == 1 in Python) nor a float (1.0 included)."""
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    """An int or float and not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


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
            out.append((where, f"got {_tname(v)} {short(v)}, expected a mapping"))
            return None
        res = {}
        for key in v:
            if key not in f.fields:
                near = ", ".join(sorted(f.fields))
                out.append((_join(path, key), f"unknown key (value {short(v[key], 30)}); expected one of: {near}"))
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
            out.append((where, f"got {_tname(v)} {short(v)}, expected a list"))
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
            out.append((where, f"got {_tname(v)} {short(v)}, expected true or false"))
            return None
        return v
    if k == "str":
        if not isinstance(v, str):
            out.append((where, f"got {_tname(v)} {short(v)}, expected a string"))
            return None
        if f.choices is not None and v not in f.choices:
            out.append((where, f"got {short(v)}, expected one of {', '.join(map(str, f.choices))}"))
            return None
        return _post(v, f, where, out)
    if k in ("int", "float"):
        # the one type rule of numeric fields: a bool is never a number, an int field refuses floats (1.0 too)
        if not (is_integer(v) if k == "int" else is_number(v)):
            want = "an integer (no decimal point)" if k == "int" else "a number"
            out.append((where, f"got {_tname(v)} {short(v)}, expected {want}"))
            return None
        if k == "float":
            try:
                v = float(v)
            except OverflowError:
                v = math.inf
            if not math.isfinite(v):
                out.append((where, f"got {short(v)}, expected a finite number"))
                return None
        if f.min is not None and v < f.min:
            out.append((where, f"got {short(v)}, expected >= {f.min}"))
            return None
        if f.max is not None and v > f.max:
            out.append((where, f"got {short(v)}, expected <= {f.max}"))
            return None
        if f.choices is not None and v not in f.choices:
            out.append((where, f"got {short(v)}, expected one of {f.choices}"))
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
    k = key if isinstance(key, str) and key.isprintable() and len(key) <= 40 else short(key, 40)
    return f"{path}.{k}" if path else k


def load_named_document(name_or_path, package: str, folder: str, what: str, shipped: list[str]) -> Any:
    """Parse a YAML document given by file path, or by the name of one shipped in `package/folder/NAME.yaml`.

    Errors (unreadable file, unknown name, not UTF-8, YAML syntax, duplicate keys, aliases) are
    ConfigErrors naming the file or name. Returns (document, source) where source names it in later errors.
    """
    from importlib import resources
    from pathlib import Path

    s = str(name_or_path)
    p = Path(s)
    if p.suffix in (".yaml", ".yml") or p.exists():
        try:
            with p.open("rb") as fh:
                data = fh.read(MAX_FILE_BYTES + 1)
        except OSError as e:
            raise ConfigError([("", f"cannot read {what} file: {e.strerror or e}")], s) from None
        source = s
    else:
        f = resources.files(package) / folder / f"{s}.yaml"
        if not f.is_file():
            shown = ", ".join(shipped)
            raise ConfigError([("", f"no shipped {what} named {short(s)}; give a .yaml file or one of: {shown}")],
                              _cut(s, 60))
        data = f.read_bytes()
        source = f"{what} {s}"
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError([("", f"file larger than {MAX_FILE_BYTES} bytes; a {what} file is a few kB")], source)
    return load_yaml_text(decode_utf8(data, source), source), source


def decode_utf8(data: bytes, source: str) -> str:
    """Strict UTF-8 (a UTF-8 byte-order mark is allowed); else a ConfigError naming the byte offset."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        hint = " (a UTF-16 byte-order mark)" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else ""
        raise ConfigError([("", f"not UTF-8: byte 0x{data[e.start]:02x} at offset {e.start}{hint}; "
                                f"save the file as UTF-8 text")], source) from None


@functools.lru_cache(maxsize=1)
def _safe_loader():
    """yaml.SafeLoader refusing duplicate keys (naming the key and its line) and aliases.

    Aliases are refused outright rather than budgeted: the validator and the error messages walk the
    expanded tree, so a handful of nested aliases is an exponential document (a "billion laughs"), and a
    build file is short enough to write every value where it applies. Anchors alone are harmless."""
    import yaml

    class StrictLoader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                ev = self.peek_event()
                raise yaml.composer.ComposerError(
                    None, None, f"alias *{ev.anchor} is not allowed: write the value out in place", ev.start_mark)
            return super().compose_node(parent, index)

        def construct_mapping(self, node, deep=False):
            if isinstance(node, yaml.MappingNode):
                seen = {}
                for key_node, _ in node.value:
                    try:
                        key = self.construct_object(key_node, deep=True)
                        hash(key)
                    except (TypeError, yaml.YAMLError):
                        continue  # reported by the base class (unhashable key)
                    if key in seen:
                        raise yaml.constructor.ConstructorError(
                            None, None, f"duplicate key {short(key, 40)} (first at line {seen[key] + 1}): "
                                        f"keep one of the two", key_node.start_mark)
                    seen[key] = key_node.start_mark.line
            return super().construct_mapping(node, deep=deep)

    return StrictLoader


def load_yaml_text(text: str, source: str) -> Any:
    """Parse YAML with the strict safe loader; every failure becomes a one-line ConfigError naming the
    position (line and column, or character offset) and what is wrong."""
    import yaml

    try:
        return yaml.load(text, Loader=_safe_loader())
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown position"
        raise ConfigError([("", f"YAML error at {where}: {_cut(str(e.problem or e.context or 'syntax'), 120)}")],
                          source) from None
    except yaml.reader.ReaderError as e:
        raise ConfigError([("", f"YAML error: character {e.character!r} at offset {e.position} is not allowed "
                                f"(control characters cannot appear in a YAML file)")], source) from None
    except RecursionError:
        raise ConfigError([("", "YAML error: nested too deeply")], source) from None
    except yaml.YAMLError as e:
        raise ConfigError([("", f"YAML error: {_cut(str(e), 120)}")], source) from None
    except (ValueError, OverflowError, TypeError) as e:  # a scalar the safe constructors cannot build
        raise ConfigError([("", f"YAML error: a value cannot be read ({type(e).__name__}); check numbers and "
                                f"timestamps")], source) from None
