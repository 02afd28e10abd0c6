#!/usr/bin/env python3
"""The layout move of the amrd repository, mechanical and idempotent.

Run from the root of a checkout (a clean work tree):   python3 relayout.py [--dry-run] [--no-verify] [--no-tests]

1. plan: every module of amrd/ and hil/ and every test file gets its new place, from the table MOVES
   (old dotted module -> new) and the pattern rules RULES (so modules added after the table was written,
   e.g. amrd/io/can_<x>.py, land in the right folder); whatever is left at the amrd/ or hil/ root and is
   not in KEEP is printed as UNMAPPED (it stays where it is);
2. relative imports -> absolute (in every project file), so that a moved file keeps its meaning;
3. git mv of the files (and of the shipped build files); __init__.py for every new package;
4. rewrite of every reference: dotted module names in all text (imports, mock.patch targets,
   `python -m ...`, subprocess and importlib strings, entry points, docs), `from PKG import MODULE`
   statements, `from standin import ...` (the tests' stand-ins now in amrd.testing), file paths
   (amrd/io/can_link.py -> amrd/io/can/link.py) in docs, README, Makefile, .ci/run, scripts/, systemd/,
   `__file__`-relative paths of moved files (one more folder level -> one more parent), pyproject's
   package data, the shipped builds' resource folder;
5. verify: every module imports (one interpreter per package), no import cycle among project modules at
   import time (static graph of module-level imports), then the fast unit tests (tests/unit).

Idempotent: a second run finds nothing to move and rewrites nothing (the moves done are recorded in
.git/relayout-moves.json so that a later run, e.g. after a late merge that still names old modules,
rewrites those names too).
"""
from __future__ import annotations

import argparse
import ast
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import importgraph  # noqa: E402

# ---------------------------------------------------------------------------------------------- the plan
MOVES = {
    # amrd: the build file
    "amrd.schema": "amrd.build.schema",
    "amrd.config": "amrd.build.config",
    "amrd.build_fields": "amrd.build.fields",
    "amrd.build_checks": "amrd.build.checks",
    "amrd.buildcheck": "amrd.cli.check",
    "amrd.sections": "amrd.build.sections",
    "amrd.calibration": "amrd.build.calibration",
    "amrd.endpoints": "amrd.build.endpoints",
    "amrd.keyspace": "amrd.build.keyspace",
    "amrd.buildref": "amrd.build.reference",
    # amrd: simulation
    "amrd.sim": "amrd.sim.simulate",
    "amrd.sim_inputs": "amrd.sim.inputs",
    "amrd.obstacle_paths": "amrd.sim.obstacle_paths",
    "amrd.plots": "amrd.sim.plots",
    "amrd.metrics": "amrd.sim.metrics",
    # amrd: bench
    "amrd.cyclictest": "amrd.bench.cyclictest",
    "amrd.benchsupport": "amrd.bench.support",
    # amrd: the amrd command
    "amrd.cli": "amrd.cli.main",
    "amrd.cli_run": "amrd.cli.run",
    "amrd.install": "amrd.cli.install",
    # amrd.io
    "amrd.io.router_watch": "amrd.io.zenoh.router_watch",
    # hil: the simulated world
    "hil.plant": "hil.world.plant",
    "hil.nodes": "hil.world.nodes",
    "hil.mocap": "hil.world.mocap",
    "hil.faults": "hil.world.faults",
    "hil.miswire": "hil.world.miswire",
    "hil.servo_timing": "hil.world.servo_timing",
    "hil.actuators": "hil.world.actuators",
    "hil.support": "hil.world.support",
    # hil: processes
    "hil.child": "hil.procs.child",
    "hil.node_process": "hil.procs.node_process",
    "hil.mocap_process": "hil.procs.mocap_process",
    "hil.stepper": "hil.procs.stepper",
    "hil.router": "hil.procs.router",
    "hil.xbus": "hil.procs.xbus",
    "hil.truth_shm": "hil.procs.truth_shm",
    # hil: running a scenario
    "hil.rig": "hil.run.rig",
    "hil.runner": "hil.run.runner",
    "hil.run_lockstep": "hil.run.lockstep",
    "hil.run_realtime": "hil.run.realtime",
    "hil.run_xproc": "hil.run.xproc",
    "hil.serve": "hil.run.serve",
    "hil.recording": "hil.run.recording",
    "hil.drive": "hil.run.drive",
    "hil.handshake": "hil.run.handshake",
    "hil.options": "hil.run.options",
    "hil.scenario": "hil.run.scenario",
    "hil.direct": "hil.run.direct",
    # hil: results
    "hil.metrics": "hil.results.metrics",
    "hil.attribution": "hil.results.attribution",
    "hil.report": "hil.results.report",
    "hil.foxglove_mcap": "hil.results.mcap",
    "hil.slip": "hil.results.slip",
    "hil.soak": "hil.results.soak",
    "hil.cpu_usage": "hil.results.cpu_usage",
    # hil: studies built on runs
    "hil.fleet": "hil.studies.fleet",
    "hil.fleet_cli": "hil.studies.fleet_cli",
    "hil.fleet_robot": "hil.studies.fleet_robot",
    "hil.commission": "hil.studies.commission",
    "hil.perf_matrix": "hil.studies.perf_matrix",
    "hil.lift_experiment": "hil.studies.lift_experiment",
    "hil.phase_ab": "hil.studies.phase_ab",
}

# pattern rules for modules the table does not name (first match wins); \1 is the captured tail
RULES = [
    (r"amrd\.io\.can_(\w+)", r"amrd.io.can.\1"),
    (r"amrd\.io\.zenoh_(\w+)", r"amrd.io.zenoh.\1"),
    (r"amrd\.io\.router_(\w+)", r"amrd.io.zenoh.router_\1"),
    (r"amrd\.cli_(\w+)", r"amrd.cli.\1"),
    (r"amrd\.install_(\w+)", r"amrd.cli.install_\1"),
    (r"amrd\.sim_(\w+)", r"amrd.sim.\1"),
    (r"amrd\.(?:build|config)_(\w+)", r"amrd.build.\1"),
    (r"amrd\.bench_(\w+)", r"amrd.bench.\1"),
    (r"amrd\.plot_(\w+)", r"amrd.sim.plot_\1"),
    (r"hil\.run_(\w+)", r"hil.run.\1"),
    (r"hil\.(\w+)_process", r"hil.procs.\1_process"),
    (r"hil\.fleet_(\w+)", r"hil.studies.fleet_\1"),
    (r"hil\.(\w*miswire\w*|\w*fault\w*|\w*plant\w*|\w*node\w*|\w*mocap\w*)", r"hil.world.\1"),
    (r"hil\.(\w*metric\w*|\w*report\w*|\w*attribution\w*|\w*mcap\w*)", r"hil.results.\1"),
    (r"hil\.(\w*experiment\w*|\w*matrix\w*|\w*study\w*)", r"hil.studies.\1"),
]

# what stays at a package's root (the vocabulary every part shares; the command lines)
KEEP = {"amrd", "amrd.version", "amrd.extras", "amrd.payloads", "amrd.jsonsafe", "amrd.atomicfile",
        "amrd.trajectory_file", "amrd.pipes", "hil", "hil.cli", "amrd.io.links", "amrd.io.sdnotify", "amrd.io"}

# data folders that move with their package (old path -> new path)
DATA_MOVES = {"amrd/builds": "amrd/build/builds"}
# resource lookups of the moved data: (old text, new text)
RESOURCE_TEXT = [
    ('resources.files("amrd") / "builds"', 'resources.files("amrd.build") / "builds"'),
    ('"amrd", "builds"', '"amrd.build", "builds"'),
    ('"amrd" / "builds"', '"amrd" / "build" / "builds"'),
    ('amrd = ["builds/*.yaml"]', '"amrd.build" = ["builds/*.yaml"]'),
]

# tests by layer: (regex on the file name, folder); first match wins, the rest -> tests/unit/amrd
TEST_RULES = [
    (r"test_protocol_\w+\.py", "tests/unit/firmware_protocol"),
    (r"test_plant_\w+\.py", "tests/unit/hil"),
    (r"test_(hil_\w+|fleet|perf_matrix|commission|commission_calibrated_run|soak_rss_series|lift_sequence_hil)\.py", "tests/hil"),
    (r"test_(e2e_\w+|daemon_service|vcan_\w+|zenoh_security|zenoh_acl_matrix|zenoh_fifo|hardening_zenoh|"
     r"amrctl|amrctl_\w+|install|perf_loop|foxglove|bench_fd|operator_consistency|\w+_kill|recording_durable)\.py",
     "tests/system"),
]
TEST_DEFAULT = "tests/unit/amrd"
# the tests' stand-ins (tests/standin.py re-exports them): name -> (module, name there)
STANDIN = {
    "LockStep": ("amrd.testing.lockstep", "LockStep"),
    "pose_doc": ("amrd.testing.lockstep", "pose_doc"),
    "standin_build": ("amrd.testing.lockstep", "standin_build"),
    "test_build": ("amrd.testing.lockstep", "standin_build"),
    "StandInPlant": ("amrd.testing.standin", "StandInPlant"),
    "virtual_channel": ("amrd.testing.buses", "virtual_channel"),
    "drain": ("amrd.testing.buses", "drain"),
    "FlakyBus": ("amrd.testing.buses", "FlakyBus"),
}

PKGS = ("amrd", "hil", "firmware_protocol")
# the docstring of each new package
PACKAGE_DOCS = {
    "amrd/build": "The build file: its schema, the `Build` type, its sections, calibration, endpoints and checks; "
                  "the shipped builds (builds/*.yaml).",
    "amrd/sim": "Simulation without the daemon: `amrd sim`, its inputs, obstacle paths, the figures of a run.",
    "amrd/cli": "The `amrd` command: run, check-config, sim, bench, install-service.",
    "amrd/io/can": "The daemon's CAN link over python-can: setup, RX, TX, the guard, tables, trace, several buses.",
    "amrd/io/zenoh": "The daemon's zenoh link: the session's config, the link, the router watch.",
    "hil/world": "The simulated robot and its surroundings: plant, virtual nodes, mocap, faults, miswiring.",
    "hil/procs": "HIL parts in processes of their own: child processes, the cross-process bus, the zenoh router.",
    "hil/run": "Running a scenario: the rig, lock-step and real-time drivers, serving, the recording.",
    "hil/results": "What a run gives: metrics, attribution, the report and its MCAP recording.",
    "hil/studies": "Studies made of many runs: the fleet, commissioning, the performance matrix, experiments.",
}
TEXT_GLOBS = ["README.md", "Makefile", "pyproject.toml", ".ci/*", "docs/**/*.md", "docs/**/*.json", "systemd/*",
              "scripts/**/*", "tests/**/*.py", "amrd/**/*.py", "hil/**/*.py", "firmware_protocol/**/*",
              "hil/scenarios/*.yaml", "amrd/**/*.yaml", ".gitignore"]
STATE = ".git/relayout-moves.json"


def sh(*cmd, check=True, **kw):
    return subprocess.run(cmd, check=check, text=True, capture_output=True, **kw)


def mod_of(path: Path) -> str:
    parts = list(path.with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def path_of(mod: str, is_pkg: bool = False) -> Path:
    p = Path(*mod.split("."))
    return p / "__init__.py" if is_pkg else p.with_suffix(".py")


def tracked_py(root: Path) -> list[Path]:
    out = sh("git", "ls-files", "*.py", cwd=root).stdout.split()
    return [Path(p) for p in out if (root / p).exists()]


def plan(root: Path) -> tuple[dict[str, str], list[str]]:
    """old module -> new module for what exists now at its old place; and the unmapped root modules."""
    moves, unmapped = {}, []
    for p in tracked_py(root):
        if p.parts[0] not in ("amrd", "hil") or p.name == "__init__.py":
            continue
        m = mod_of(p)
        new = MOVES.get(m)
        if new is None:
            for pat, rep in RULES:
                if re.fullmatch(pat, m):
                    new = re.sub(pat, rep, m)
                    break
        if new is None or new == m:
            # only the two package roots and amrd/io are shelves to empty; subpackages are already rooms
            if m not in KEEP and (m.count(".") == 1 or (m.startswith("amrd.io.") and m.count(".") == 2)):
                unmapped.append(str(p))
            continue
        if (root / path_of(new)).exists():
            unmapped.append(f"{p} (its target {path_of(new)} exists already: left in place)")
            continue
        moves[m] = new
    return moves, unmapped


def test_moves(root: Path) -> dict[str, str]:
    out = {}
    for p in sorted((root / "tests").glob("test_*.py")):
        dest = TEST_DEFAULT
        for pat, folder in TEST_RULES:
            if re.fullmatch(pat, p.name):
                dest = folder
                break
        out[f"tests/{p.name}"] = f"{dest}/{p.name}"
    # a test that imports another test module (`from test_amrctl import FakeDaemon`) goes to its folder
    uses = {}
    for p in sorted((root / "tests").glob("test_*.py")):
        uses[f"tests/{p.name}"] = sorted(set(re.findall(r"^\s*(?:from|import) (test_\w+)", p.read_text(), re.M)))
    for _ in range(5):
        for f, deps in uses.items():
            for d in deps:
                dep = out.get(f"tests/{d}.py")
                if dep and Path(dep).parent != Path(out[f]).parent:
                    out[f] = str(Path(dep).parent / Path(f).name)
    return out


# ---------------------------------------------------------------------------------------------- rewriting
def absolute_imports(root: Path, files: list[Path]) -> int:
    """`from .x import y` -> `from pkg.x import y` in the project's packages (before anything moves)."""
    changed = 0
    for p in files:
        if p.parts[0] not in ("amrd", "hil"):  # firmware_protocol stays where it is
            continue
        src = (root / p).read_text()
        try:
            tree = ast.parse(src)
        except SyntaxError:
            print(f"  cannot parse {p}: relative imports left as they are")
            continue
        mod = mod_of(p)
        is_pkg = p.name == "__init__.py"
        lines = src.splitlines(keepends=True)
        edits = []
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and n.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                if n.level > 1:
                    base = base[: len(base) - (n.level - 1)]
                absmod = ".".join(base + ([n.module] if n.module else []))
                edits.append((n.lineno - 1, n.col_offset, absmod))
        for ln, col, absmod in sorted(edits, reverse=True):
            line = lines[ln]
            m = re.compile(r"from\s+\.+[\w.]*\s+import\b").match(line, col)
            if not m:
                print(f"  {p}:{ln + 1}: relative import not in the expected form, left as is")
                continue
            lines[ln] = line[:col] + f"from {absmod} import" + line[m.end():]
        if edits:
            (root / p).write_text("".join(lines))
            changed += 1
    return changed


def dotted_rewriter(pairs: dict[str, str], new_modules: set[str], first_run_old: set[str]):
    """A function text -> text replacing every dotted name that starts with an old module name.

    A name that already starts with a new module (longer than the old prefix it also starts with) is new
    and left alone; a bare old name that is now a package name (amrd.sim, amrd.cli) is rewritten only on
    the run that moves it."""
    olds = sorted(pairs, key=len, reverse=True)
    tok = re.compile(r"(?<![\w.])(?:" + "|".join(re.escape(o) for o in olds) + r")(?:\.\w+)*(?![\w])")

    def longest(name: str, among) -> str | None:
        parts = name.split(".")
        for i in range(len(parts), 0, -1):
            c = ".".join(parts[:i])
            if c in among:
                return c
        return None

    def repl(m: re.Match) -> str:
        name = m.group(0)
        old = longest(name, pairs)
        if old is None:
            return name
        new = longest(name, new_modules)
        if new is not None and len(new) > len(old):
            return name
        if name == old and old in new_modules and old not in first_run_old:
            return name
        return pairs[old] + name[len(old):]

    return lambda text: tok.sub(repl, text) if olds else text


def path_rewriter(path_pairs: dict[str, str]):
    olds = sorted(path_pairs, key=len, reverse=True)
    if not olds:
        return lambda text: text
    rx = re.compile(r"(?<![\w/.-])(?:" + "|".join(re.escape(o) for o in olds) + r")(?![\w])")
    return lambda text: rx.sub(lambda m: path_pairs[m.group(0)], text)


def from_imports(src: str, moved: dict[str, str], path: str) -> str:
    """`from PKG import MOD [as X]` where PKG.MOD moved -> `from NEWPKG import NEWMOD [as X]`;
    `from standin import ...` -> the amrd.testing modules."""
    try:
        tree = ast.parse(src)
    except SyntaxError:
        return src
    lines = src.splitlines(keepends=True)
    edits = []
    for n in ast.walk(tree):
        if not isinstance(n, ast.ImportFrom) or n.level or not n.module:
            continue
        groups: dict[str, list[str]] = {}
        touched = False
        for a in n.names:
            full = f"{n.module}.{a.name}"
            if n.module == "standin" and a.name in STANDIN:
                tmod, tname = STANDIN[a.name]
                alias = a.asname or (a.name if tname != a.name else None)
                groups.setdefault(tmod, []).append(tname + (f" as {alias}" if alias and alias != tname else ""))
                touched = True
            elif full in moved:
                parent, _, leaf = moved[full].rpartition(".")
                alias = a.asname or a.name
                groups.setdefault(parent, []).append(leaf + (f" as {alias}" if alias != leaf else ""))
                touched = True
            else:
                groups.setdefault(n.module, []).append(a.name + (f" as {a.asname}" if a.asname else ""))
        if touched:
            edits.append((n, groups))
    for n, groups in sorted(edits, key=lambda e: e[0].lineno, reverse=True):
        first, last = n.lineno - 1, n.end_lineno - 1
        indent = lines[first][: n.col_offset]
        tail = lines[last][n.end_col_offset:]
        stmts = [f"from {mod} import {', '.join(names)}" for mod, names in groups.items()]
        text = ("\n" + indent).join(stmts)
        lines[first: last + 1] = [indent + text + tail]
    return "".join(lines)


def file_depth_fix(src: str, delta: int) -> str:
    """Paths taken from __file__ in a file that moved `delta` folders deeper."""
    if delta == 0:
        return src
    src = re.sub(r"Path\(__file__\)\.resolve\(\)\.parents\[(\d+)\]",
                 lambda m: f"Path(__file__).resolve().parents[{int(m.group(1)) + delta}]", src)
    src = re.sub(r"Path\(__file__\)\.resolve\(\)\.parent(?![\w\[s])",
                 f"Path(__file__).resolve().parents[{delta}]", src)

    def dirnames(m):
        k = m.group(0).count("os.path.dirname(")
        return "os.path.dirname(" * (k + delta) + "os.path.abspath(__file__)" + ")" * (k + delta)
    src = re.sub(r"(?:os\.path\.dirname\()+os\.path\.abspath\(__file__\)\)+", dirnames, src)
    return src


def text_files(root: Path) -> list[Path]:
    tracked = set(sh("git", "ls-files", cwd=root).stdout.split())
    out = []
    for g in TEXT_GLOBS:
        for p in root.glob(g):
            rel = str(p.relative_to(root))
            if p.is_file() and rel in tracked:
                out.append(Path(rel))
    return sorted(set(out))



# ---------------------------------------------------------------------------------------------- splits
# top-level definitions moved out of a module into a new one (the old module imports back what it uses, so
# its public names stay): (file, new file, names, docstring of the new file)
SPLITS = [
    ("amrd/build/config.py", "amrd/build/fields.py", ["_positive", "TRACE_SUFFIXES", "_check_trace_suffix", "SCHEMA"],
     "The fields of a build file: every section and key, its type, range, default and meaning (`SCHEMA`),\n"
     "checked one at a time by `amrd.build.schema.validate`; the checks across fields are in\n"
     "`amrd.build.checks`, the `Build` type in `amrd.build.config`."),
]


def split_module(root: Path, src_path: str, dst_path: str, names: list[str], doc: str) -> bool:
    src_f, dst_f = root / src_path, root / dst_path
    if not src_f.exists() or dst_f.exists():
        return False
    src = src_f.read_text()
    tree = ast.parse(src)
    lines = src.splitlines(keepends=True)
    moved, imports, last_import = [], [], 0
    for n in tree.body:
        if isinstance(n, (ast.Import, ast.ImportFrom)):
            imports.append(n)
            last_import = n.end_lineno
        bound = ([n.name] if isinstance(n, (ast.FunctionDef, ast.ClassDef)) else
                 [t.id for t in getattr(n, "targets", []) if isinstance(t, ast.Name)])
        if any(b in names for b in bound):
            moved.append(n)
    if not moved:
        return False
    used = {x.id for n in moved for x in ast.walk(n) if isinstance(x, ast.Name)}
    head = []
    for n in imports:
        keep = [a for a in n.names if (a.asname or a.name.split(".")[0]) in used or getattr(n, "module", None) == "__future__"]
        if not keep:
            continue
        if isinstance(n, ast.Import):
            head.append(ast.unparse(ast.Import(names=keep)))
        else:
            head.append(ast.unparse(ast.ImportFrom(module=n.module, names=keep, level=n.level)))
    body = []
    for n in moved:
        first = n.lineno - 1
        while first > 0 and lines[first - 1].lstrip().startswith("#"):
            first -= 1  # the comment above a definition goes with it
        body.append("".join(lines[first:n.end_lineno]))
    head = [h + ("\n" if h.startswith("from __future__") else "") for h in head]
    dst_f.write_text(f'"""{doc}"""\n' + "\n".join(head) + "\n\n\n" + "\n\n\n".join(b.rstrip("\n") for b in body) + "\n")
    for n in sorted(moved, key=lambda n: n.lineno, reverse=True):
        first = n.lineno - 1
        while first > 0 and lines[first - 1].lstrip().startswith("#"):
            first -= 1
        end = n.end_lineno
        while end < len(lines) and not lines[end].strip():
            end += 1
        del lines[first:end]
    rest = "".join(lines)
    still = {x.id for x in ast.walk(ast.parse(rest)) if isinstance(x, ast.Name)}
    still |= set(re.findall(r"\w+", " ".join(re.findall(r"__all__\s*=\s*\[[^\]]*\]", rest))))
    public = sorted(b for b in names if b in still or not b.startswith("_"))
    # the imports only the moved code used leave the old module
    for n in sorted(imports, key=lambda n: n.lineno, reverse=True):
        if getattr(n, "module", None) == "__future__":
            continue
        keep = [a for a in n.names if (a.asname or a.name.split(".")[0]) in still
                or (a.asname or a.name.split(".")[0]) not in used]
        if len(keep) == len(n.names):
            continue
        stmt = (ast.Import(names=keep) if isinstance(n, ast.Import)
                else ast.ImportFrom(module=n.module, names=keep, level=n.level))
        lines[n.lineno - 1:n.end_lineno] = [ast.unparse(stmt) + "\n"] if keep else []
        if n.end_lineno <= last_import:
            last_import -= (n.end_lineno - n.lineno + 1) - (1 if keep else 0)
    dst_mod = mod_of(Path(dst_path))
    lines[last_import:last_import] = [f"from {dst_mod} import {', '.join(public)}  # noqa: F401  (part of this module's names)\n"]
    src_f.write_text("".join(lines))
    sh("git", "add", "--", src_path, dst_path, cwd=root)
    return True


# ---------------------------------------------------------------------------------------------- hoisting
# modules whose imports are lazy on purpose: command lines (an error or --help answers before the whole
# program loads) and child processes (they import when told to, so that a robot already running does not
# miss its deadlines while another one loads)
LAZY_BY_DESIGN = {"hil.cli", "amrd.ctl", "amrd.cli.main", "amrd.cli.run", "hil.procs.node_process",
                  "hil.procs.mocap_process", "hil.studies.fleet_robot", "hil.procs.stepper", "hil.procs.child",
                  "hil.studies.fleet_cli", "amrd.bench"}
# optional extras that stay lazy wherever they are imported (a module that imports one of them at its top
# is heavy, and so is every module that imports a heavy one at its top)
HEAVY = {"matplotlib", "pymunk", "foxglove", "numba", "rich", "mcap", "websockets", "mcap_protobuf"}
# layers of amrd (an import may only go to the same or a lower rank: no arrow up)
RANKS = [("amrd.pipes", 0), ("amrd.extras", 0), ("amrd.jsonsafe", 0), ("amrd.atomicfile", 0),
         ("firmware_protocol", 0), ("amrd.build", 1), ("amrd.model", 2), ("amrd.payloads", 3),
         ("amrd.trajectory_file", 3), ("amrd.version", 3), ("amrd.control", 3), ("amrd.runtime", 4), ("amrd.io", 5),
         ("amrd.testing", 6), ("amrd.sim", 6), ("amrd.commission", 6), ("amrd.bench", 7), ("amrd.ctl", 7),
         ("amrd.cli", 8), ("hil", 9)]


def rank(mod: str) -> int:
    for prefix, r in RANKS:
        if mod == prefix or mod.startswith(prefix + "."):
            return r
    return 9


def heavy_modules(root: Path, mods: dict[str, Path], graph: dict[str, set[str]]) -> set[str]:
    direct = set()
    for m, p in mods.items():
        tree = ast.parse(p.read_text())
        for n in tree.body:
            names = []
            if isinstance(n, ast.Import):
                names = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom) and not n.level and n.module:
                names = [n.module]
            elif isinstance(n, ast.Try):
                for x in n.body:
                    if isinstance(x, ast.Import):
                        names += [a.name for a in x.names]
                    elif isinstance(x, ast.ImportFrom) and x.module:
                        names.append(x.module)
            if any(x.split(".")[0] in HEAVY for x in names):
                direct.add(m)
    heavy, changed = set(direct), True
    while changed:
        changed = False
        for m, deps in graph.items():
            if m not in heavy and deps & heavy:
                heavy.add(m)
                changed = True
    return heavy


def reaches(graph: dict[str, set[str]], a: str, b: str) -> bool:
    seen, stack = set(), [a]
    while stack:
        x = stack.pop()
        if x == b:
            return True
        if x in seen:
            continue
        seen.add(x)
        stack.extend(graph.get(x, ()))
    return False


def bound_names(n) -> list[str]:
    if isinstance(n, ast.Import):
        return [a.asname or a.name.split(".")[0] for a in n.names]
    return [a.asname or a.name for a in n.names]


def hoist(root: Path) -> tuple[int, dict[str, int]]:
    """Move in-function imports of project modules to the module's top where that makes no import cycle,
    no arrow up, does not load an optional extra, clashes with no name, and the module is not lazy by
    design. Returns (hoisted, {reason: count} of those left)."""
    mods, graph, _, _, _, _ = importgraph.analyse(root)
    heavy = heavy_modules(root, mods, graph)
    hoisted, left = 0, {}

    def keep(why):
        left[why] = left.get(why, 0) + 1

    def target_of(name):
        while name:
            if name in mods:
                return name
            name = name.rpartition(".")[0]
        return None

    for mod, path in sorted(mods.items()):
        src = path.read_text()
        tree = ast.parse(src)
        top_names = {}
        for n in tree.body:
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                for b in bound_names(n):
                    top_names[b] = ast.unparse(n)
            elif isinstance(n, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef)):
                top_names[n.name] = None
            elif isinstance(n, (ast.Assign, ast.AnnAssign)):
                for t in ast.walk(n):
                    if isinstance(t, ast.Name):
                        top_names[t.id] = None
        todo, new_edges, planned = [], set(), {}
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            local = {a.arg for a in fn.args.args + fn.args.kwonlyargs + fn.args.posonlyargs}
            for x in ast.walk(fn):
                if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Store):
                    local.add(x.id)
            for n in fn.body:
                if not isinstance(n, (ast.Import, ast.ImportFrom)) or getattr(n, "level", 0):
                    continue
                if isinstance(n, ast.Import):
                    targets = [target_of(a.name) for a in n.names]
                else:
                    targets = [target_of(f"{n.module}.{a.name}") or target_of(n.module) for a in n.names]
                if not all(targets):
                    continue  # not (only) project modules
                if mod in LAZY_BY_DESIGN:
                    keep("lazy by design (command line / child process)")
                    continue
                if any(t in heavy for t in targets):
                    keep("loads an optional extra")
                    continue
                if any(rank(t) > rank(mod) for t in targets) and mod.startswith("amrd"):
                    keep("would be an arrow up")
                    continue
                g2 = {k: set(v) for k, v in graph.items()}
                for t in targets:
                    for anc in importgraph_ancestors(t, mods):
                        if anc != mod and not mod.startswith(anc + "."):
                            g2[mod].add(anc)
                if any(t != mod and reaches(g2, t, mod) for t in targets):
                    keep("would close an import loop")
                    continue
                text = ast.unparse(n)
                names = bound_names(n)
                if any(b in local and b not in names for b in names) or any(
                        b in top_names and top_names[b] != text for b in names) or any(
                        b in planned and planned[b] != text for b in names):
                    keep("name clash")
                    continue
                for b in names:
                    planned[b] = text
                graph = g2
                todo.append(n)
        if not todo:
            continue
        lines = src.splitlines(keepends=True)
        for n in sorted(todo, key=lambda n: n.lineno, reverse=True):
            del lines[n.lineno - 1: n.end_lineno]
        add = []
        for n in todo:
            t = ast.unparse(n)
            if t not in add and t not in top_names.values():
                add.append(t)
        last = 0
        for n in tree.body:
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                last = n.end_lineno
            elif isinstance(n, ast.Expr) and isinstance(getattr(n, "value", None), ast.Constant) and last == 0:
                last = n.end_lineno
        removed_before = sum(1 for n in todo if n.lineno <= last)
        at = last - removed_before
        lines[at:at] = [x + "\n" for x in sorted(add)]
        path.write_text("".join(lines))
        hoisted += len(todo)
    return hoisted, left


def importgraph_ancestors(t: str, mods) -> list[str]:
    parts = t.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1) if ".".join(parts[:i]) in mods]


# ---------------------------------------------------------------------------------------------- verify
def verify(root: Path, tests: bool) -> bool:
    ok = True
    py = root / ".venv/bin/python"
    py = str(py) if py.exists() else sys.executable
    env = dict(os.environ, PYTHONPATH=str(root))
    mods = sorted(importgraph.modules(root))
    t0 = time.monotonic()
    for pkg in PKGS:
        ms = [m for m in mods if m == pkg or m.startswith(pkg + ".")]
        code = ("import importlib, sys\nbad = []\nfor m in %r:\n    try:\n        importlib.import_module(m)\n"
                "    except Exception as e:\n        bad.append(f'{m}: {type(e).__name__}: {e}')\n"
                "print('\\n'.join(bad)); sys.exit(1 if bad else 0)\n") % ms
        r = subprocess.run([py, "-c", code], cwd=root, env=env, text=True, capture_output=True, timeout=600)
        print(f"  import every {pkg} module ({len(ms)}): {'ok' if r.returncode == 0 else 'FAILED'}")
        if r.returncode:
            ok = False
            print("    " + (r.stdout + r.stderr).strip().replace("\n", "\n    "))
    print(f"  imports checked in {time.monotonic() - t0:.0f} s")
    _, graph, infunc, private, _, _ = importgraph.analyse(root)
    loops = importgraph.cycles(graph)
    print(f"  import cycles at import time among project modules: {len(loops)}")
    for c in loops:
        ok = False
        print("    " + " <-> ".join(c))
    up = sorted({(a, b) for a, deps in graph.items() for b in deps
                 if a.startswith("amrd") and b.startswith("amrd") and rank(b) > rank(a)})
    up_f = sorted({(a, b) for a, _, b in infunc if a.startswith("amrd") and b.startswith("amrd") and rank(b) > rank(a)})
    print(f"  arrows up within amrd (build < model < control < runtime < io < commands): {len(up)} at import time"
          f", {len(up_f)} in functions")
    for a, b in up + up_f:
        print(f"    {a} -> {b}")
    print(f"  in-function imports of project modules left: {len(infunc)}; private names imported across "
          f"modules: {len(private)}")
    for m, line, name in private:
        print(f"    {m}:{line} {name}")
    leftover = [str(p) for p in (root / "tests").glob("test_*.py")]
    if leftover:
        print(f"  test files left at tests/: {leftover}")
    if tests and (root / "tests/unit").is_dir():
        t0 = time.monotonic()
        r = subprocess.run([py, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "tests/unit"], cwd=root,
                           env=env, text=True, capture_output=True, timeout=1800)
        tail = (r.stdout + r.stderr).strip().splitlines()[-3:]
        print(f"  tests/unit: {'ok' if r.returncode == 0 else 'FAILED'} in {time.monotonic() - t0:.0f} s: "
              + " | ".join(tail))
        ok = ok and r.returncode == 0
    return ok


# ---------------------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dry-run", action="store_true", help="print the plan, change nothing")
    ap.add_argument("--no-verify", action="store_true")
    ap.add_argument("--no-tests", action="store_true", help="verify imports and cycles only")
    ap.add_argument("--no-hoist", action="store_true", help="leave in-function imports where they are")
    a = ap.parse_args(argv)
    root = Path.cwd()
    if not (root / "amrd").is_dir() or not (root / "hil").is_dir() or not (root / ".git").exists():
        print("relayout: run from the root of an amrd checkout", file=sys.stderr)
        return 2
    t_start = time.monotonic()
    moves, unmapped = plan(root)
    tmoves = test_moves(root)
    state_path = root / sh("git", "rev-parse", "--git-dir", cwd=root).stdout.strip() / "relayout-moves.json"
    done = json.loads(state_path.read_text()) if state_path.exists() else {}
    print(f"relayout: {len(moves)} modules and {len(tmoves)} test files to move"
          + (f" ({len(done)} moved by an earlier run)" if done else ""))
    for o, n in sorted(moves.items()):
        print(f"  {o:34s} -> {n}")
    for o, n in sorted(tmoves.items()):
        print(f"  {o:34s} -> {n}")
    for u in unmapped:
        print(f"  UNMAPPED {u}")
    if a.dry_run:
        return 0

    files = tracked_py(root)
    n_abs = absolute_imports(root, files)
    print(f"relative imports made absolute in {n_abs} files")

    # moves on disk (the build package is amrd/build: only the root's build/ is setuptools' output)
    gi = root / ".gitignore"
    if gi.exists() and re.search(r"^build/$", gi.read_text(), re.M):
        gi.write_text(re.sub(r"^build/$", "/build/", gi.read_text(), flags=re.M))
    file_moves: dict[str, str] = {}  # old path -> new path (also for the rewriting of paths in text)
    for o, n in moves.items():
        file_moves[str(path_of(o))] = str(path_of(n))
    file_moves.update(tmoves)
    new_dirs = set()
    staged = []  # one `git add` for every old and new path (a git mv per file takes minutes on a busy host)
    for o, n in file_moves.items():
        (root / n).parent.mkdir(parents=True, exist_ok=True)
        new_dirs.add(Path(n).parent)
        os.rename(root / o, root / n)
        staged += [o, n]
    for o, n in DATA_MOVES.items():
        if (root / o).is_dir() and not (root / n).exists():
            (root / n).parent.mkdir(parents=True, exist_ok=True)
            os.rename(root / o, root / n)
            staged += [o, n]
            file_moves[o + "/"] = n + "/"
    if staged:
        sh("git", "add", "-A", "--", *staged, cwd=root)
    inits = []
    for d in sorted(new_dirs):
        for k in range(1, len(d.parts) + 1):
            sub = Path(*d.parts[:k])
            if sub.parts[0] in PKGS and not (root / sub / "__init__.py").exists():
                doc = PACKAGE_DOCS.get(str(sub))
                (root / sub / "__init__.py").write_text(f'"""{doc}"""\n' if doc else "")
                inits.append(str(sub / "__init__.py"))
    if inits:
        sh("git", "add", "--", *inits, cwd=root)
    if (root / "tests/standin.py").exists():
        sh("git", "rm", "-q", "tests/standin.py", cwd=root)

    # rewriting
    all_pairs = dict(done)
    all_pairs.update(moves)
    new_modules = set(importgraph.modules(root)) | {d.replace("/", ".") for d in map(str, new_dirs)}
    rewrite = dotted_rewriter(all_pairs, new_modules, set(moves))
    path_pairs = {**{o: n for o, n in file_moves.items()},
                  **{o[:-3]: n[:-3] for o, n in file_moves.items() if o.endswith(".py")}}
    for o, n in done.items():
        path_pairs.setdefault(str(path_of(o)), str(path_of(n)))
    prewrite = path_rewriter(path_pairs)
    depth = {n: len(Path(n).parts) - len(Path(o).parts) for o, n in file_moves.items() if o.endswith(".py")}
    changed = 0
    for p in text_files(root):
        f = root / p
        try:
            src = f.read_text()
        except UnicodeDecodeError:
            continue
        out = rewrite(src)
        out = prewrite(out)
        for old, new in RESOURCE_TEXT:
            out = out.replace(old, new)
        if p.suffix == ".py":
            out = from_imports(out, all_pairs, str(p))
            out = file_depth_fix(out, depth.get(str(p), 0))
        if p.name == "Makefile":
            out = re.sub(r"^CHECK_PATHS \?=.*$", "CHECK_PATHS ?= tests/unit", out, flags=re.M)
        if out != src:
            f.write_text(out)
            changed += 1
    print(f"references rewritten in {changed} files (staged: git add -u)")
    sh("git", "add", "-u", cwd=root)
    state_path.write_text(json.dumps(all_pairs, indent=1, sort_keys=True))
    # what may still name an old place: printed for a person to look at
    olds = sorted(all_pairs, key=len, reverse=True)
    left = []
    for p in text_files(root):
        try:
            text = (root / p).read_text()
        except UnicodeDecodeError:
            continue
        for o in olds:
            if re.search(rf"(?<![\w.]){re.escape(o)}(?![\w.])", text) and o not in new_modules:
                left.append(f"{p}: {o}")
        if re.search(r"^\s*(from standin import|import standin\b)", text, re.M):
            left.append(f"{p}: standin")
    for x in left:
        print(f"  STILL NAMES AN OLD MODULE {x}")
    for src_path, dst_path, names, doc in SPLITS:
        if split_module(root, src_path, dst_path, names, doc):
            print(f"split {src_path}: {', '.join(names)} -> {dst_path}")
    if not a.no_hoist:
        n_h, left_h = hoist(root)
        sh("git", "add", "-u", cwd=root)
        print(f"in-function imports of project modules hoisted: {n_h}; left in functions: "
              + ", ".join(f"{v} {k}" for k, v in sorted(left_h.items())))
    print(f"moved in {time.monotonic() - t_start:.1f} s")
    if a.no_verify:
        return 0
    ok = verify(root, tests=not a.no_tests)
    print(f"relayout: {'done' if ok else 'done, VERIFY FAILED (see above)'} in {time.monotonic() - t_start:.0f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
