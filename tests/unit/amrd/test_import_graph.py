"""The house's import rules, read statically from the source (scripts/importgraph.py):
no import loops (at module level, or closed by an import inside a function), no private name imported
from another module, and imports one-directional: model <- control <- runtime <- io / cli, amrd never
imports hil, firmware_protocol imports neither."""
from __future__ import annotations

import functools
from pathlib import Path

import pytest

from amrd.testing.inprocess import script_module

pytestmark = pytest.mark.xdist_group("test_import_graph")  # the import graph, scanned once: one pytest-xdist worker runs all of them

ROOT = Path(__file__).resolve().parents[3]


@functools.lru_cache(maxsize=1)
def _graph():
    """The tree read once for the three tests (they only read it)."""
    ig = script_module("importgraph")
    mods, graph, infunc, private, _classes, _funcs = ig.analyse(ROOT)
    return ig, mods, graph, infunc, private


def test_no_import_loops_and_none_hidden_in_functions():
    ig, _mods, graph, infunc, _private = _graph()
    assert ig.cycles(graph) == []
    hidden = []
    for mod, line, t in infunc:
        g2 = {k: set(v) for k, v in graph.items()}
        g2[mod].add(t)
        if any(mod in c and t in c for c in ig.cycles(g2)):
            hidden.append(f"{mod}:{line} -> {t}")
    assert hidden == []


def test_no_private_name_crosses_modules():
    *_, private = _graph()
    assert [f"{m}:{line} {name}" for m, line, name in private] == []


# (importer prefix, imported prefix) pairs that point up the layers
FORBIDDEN = [
    ("amrd.model", "amrd.control"), ("amrd.model", "amrd.runtime"), ("amrd.model", "amrd.io"),
    ("amrd.control", "amrd.runtime"), ("amrd.control", "amrd.io"),
    ("amrd.runtime", "amrd.io"), ("amrd.runtime", "amrd.ctl"),
    ("amrd", "hil"), ("firmware_protocol", "amrd"), ("firmware_protocol", "hil"),
]


def test_imports_point_down_the_layers():
    _ig, _mods, graph, infunc, _private = _graph()
    edges = {(m, t) for m, ts in graph.items() for t in ts} | {(m, t) for m, _line, t in infunc}
    up = sorted(f"{m} -> {t}" for m, t in edges for a, b in FORBIDDEN
                if (m == a or m.startswith(a + ".")) and (t == b or t.startswith(b + ".")))
    assert up == []
