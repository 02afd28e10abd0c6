"""The build-file reference (docs/build-reference.md) generated from the schema (`amrd.build.config.SCHEMA`): every
key with its type, default, bounds and meaning. `python -m amrd.build.reference > docs/build-reference.md`."""
from __future__ import annotations

from amrd.build.config import SCHEMA
from amrd.build.schema import Field

HEADER = """# Build file reference

Generated from the schema (`amrd/build/config.py`) by `python -m amrd.build.reference > docs/build-reference.md`;
`tests/unit/amrd/test_config.py` checks that it is current and that every key has a meaning. Units are SI
(docs/design.md §Conventions); indices in build files are 1-based. The shipped builds are in
`amrd/build/builds/` (which of `paper-n8`'s values are the paper's: the comments in that file).

| key | type | default | range / choices | meaning |
| --- | --- | --- | --- | --- |
"""


def leaves(f: Field, path: str = ""):
    """(dotted key, Field) of every leaf of the schema, in the schema's order."""
    if f.kind == "map" and f.fields:
        for k, c in f.fields.items():
            yield from leaves(c, f"{path}.{k}" if path else k)
    else:
        yield path, f


def _type(f: Field) -> str:
    if f.kind == "list":
        return f"list of {_type(f.item)}" + (f" ({f.length})" if f.length else "")
    if f.kind == "map":
        return "mapping"
    return f.kind + (" or null" if f.nullable else "")


def _default(f: Field) -> str:
    if f.required:
        return "required"
    if f.default is None:
        return "null"
    if f.default == "":
        return '`""`'
    return f"`{f.default}`".replace("True", "true").replace("False", "false")


def _range(f: Field) -> str:
    g = f.item if f.kind == "list" and f.item is not None else f
    if g.choices:
        return ", ".join(f"`{c}`" for c in g.choices)
    if g.min is not None or g.max is not None:
        return f"[{'' if g.min is None else f'{g.min:g}'}, {'' if g.max is None else f'{g.max:g}'}]"
    return ""


def reference_markdown() -> str:
    rows = [f"| `{k}` | {_type(f)} | {_default(f)} | {_range(f)} | {(f.doc or '').replace('|', chr(92) + '|')} |"
            for k, f in leaves(SCHEMA)]
    return HEADER + "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(reference_markdown(), end="")
