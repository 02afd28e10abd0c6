"""Static import picture of a checkout: modules, folders, module-level import cycles,
in-function imports of project modules, private names imported across modules,
largest classes and functions.  Run from the checkout root:  python importgraph.py"""
from __future__ import annotations

import ast
import sys
from collections import deque
from pathlib import Path

PKGS = ("amrd", "firmware_protocol", "hil")


def modules(root: Path) -> dict[str, Path]:
    out = {}
    for pkg in PKGS:
        for p in sorted((root / pkg).rglob("*.py")):
            rel = p.relative_to(root).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def resolve(mod: str, is_pkg: bool, level: int, name: str | None) -> str:
    if level == 0:
        return name or ""
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def in_type_checking(node, parents) -> bool:
    p = parents.get(node)
    while p is not None:
        if isinstance(p, ast.If) and "TYPE_CHECKING" in ast.unparse(p.test):
            return True
        p = parents.get(p)
    return False


def analyse(root: Path):
    mods = modules(root)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    infunc: list[tuple[str, int, str]] = []
    private: list[tuple[str, int, str]] = []
    classes: list[tuple[int, str]] = []
    funcs: list[tuple[int, str]] = []

    def target(name: str) -> str | None:
        while name:
            if name in mods:
                return name
            name = name.rpartition(".")[0]
        return None

    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        is_pkg = path.name == "__init__.py"
        parents, nodes, todo = {}, [], deque([tree])
        while todo:  # every node in ast.walk's order, each one's parent noted on the way
            n = todo.popleft()
            for c in ast.iter_child_nodes(n):
                parents[c] = n
                todo.append(c)
            nodes.append(n)
        for n in nodes:
            if isinstance(n, ast.ClassDef):
                classes.append((n.end_lineno - n.lineno + 1, f"{mod}.{n.name}"))
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                funcs.append((n.end_lineno - n.lineno + 1, f"{mod}.{n.name}"))
            if not isinstance(n, (ast.Import, ast.ImportFrom)):
                continue
            names = []
            if isinstance(n, ast.Import):
                names = [(a.name, None) for a in n.names]
            else:
                base = resolve(mod, is_pkg, n.level, n.module)
                for a in n.names:
                    full = f"{base}.{a.name}"
                    names.append((full if full in mods else base, a.name))
            p, fn = parents.get(n), False
            while p is not None:
                if isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    fn = True
                p = parents.get(p)
            for full, alias in names:
                t = target(full)
                if t is None:
                    continue
                if alias and alias.startswith("_") and not alias.startswith("__") and t != mod:
                    private.append((mod, n.lineno, f"{t}.{alias}"))
                if fn:
                    infunc.append((mod, n.lineno, t))
                elif not in_type_checking(n, parents) and t != mod:
                    graph[mod].add(t)
                    # importing a.b.c imports a and a.b too
                    parts = t.split(".")
                    for i in range(1, len(parts)):
                        anc = ".".join(parts[:i])
                        if anc in mods and anc != mod and not mod.startswith(anc + "."):
                            graph[mod].add(anc)
    return mods, graph, infunc, private, classes, funcs


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            strong(v)
    return out


def report(root: Path, verbose: bool = False) -> dict:
    mods, graph, infunc, private, classes, funcs = analyse(root)
    loops = cycles(graph)
    folders = sorted({m.rpartition(".")[0] for m in mods if "." in m})
    lines = sum(len(p.read_text().splitlines()) for p in mods.values())
    # in-function imports that close a cycle (the edge would make a loop at module level)
    hidden = []
    for mod, line, t in infunc:
        g2 = {k: set(v) for k, v in graph.items()}
        g2[mod].add(t)
        for comp in cycles({k: g2[k] for k in g2}):
            if mod in comp and t in comp:
                hidden.append((mod, line, t))
                break
    print(f"modules {len(mods)}, lines {lines}, folders {len(folders)}")
    for pkg in PKGS:
        root_mods = [m for m in mods if m.startswith(pkg + ".") and m.count(".") == 1 and (mods[m].name != "__init__.py")]
        print(f"  {pkg}/ root modules: {len(root_mods)}")
    print(f"module-level import cycles: {len(loops)}")
    for c in loops:
        print("   ", " <-> ".join(c))
    print(f"in-function imports of project modules: {len(infunc)}; of them closing a loop: {len(hidden)}")
    for h in hidden:
        print(f"    {h[0]}:{h[1]} -> {h[2]}")
    print(f"private names imported across modules: {len(private)}")
    for p in private:
        print(f"    {p[0]}:{p[1]} {p[2]}")
    classes.sort(reverse=True)
    funcs.sort(reverse=True)
    print("largest classes:", ", ".join(f"{n} {l}" for l, n in classes[:5]))
    print("largest functions:", ", ".join(f"{n} {l}" for l, n in funcs[:5]))
    if verbose:
        for mod, line, t in infunc:
            print(f"  infunc {mod}:{line} -> {t}")
    return {"loops": loops, "infunc": infunc, "hidden": hidden, "private": private}


if __name__ == "__main__":
    report(Path.cwd(), "-v" in sys.argv)
