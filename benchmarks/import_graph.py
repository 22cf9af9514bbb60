"""Check segtopo's import graph: no cycle, no arrow up (CONVENTIONS.md "who imports whom").

    python benchmarks/import_graph.py            # prints the stage-level arrows and problems

Every ``import`` / ``from ... import`` of a segtopo module in ``segtopo/**/*.py`` is an
arrow, at module level or inside a function alike (a lazy import is still a dependency).
Modules are grouped into the floors of CONVENTIONS.md:

    0 ground: _columns, _validate, _atomic, _drift, _package, __init__ (version only)
    1 stages: io, segment, topology, track, lineage, stats, models, compare, synthetic, vertex
    2 figures
    3 report, pipeline
    4 cli (and __main__)

An arrow up is a module importing from a higher floor. A package's ``__init__`` importing
its own submodules is the package's public face, not an arrow between modules; a submodule
importing its package's ``__init__`` is an arrow up (the shared piece belongs one floor
down). Cycles are looked for among modules (strongly connected components). Exit code 1 when
there is a cycle or an arrow up.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "segtopo"
FLOORS = {
    "_columns": 0, "_validate": 0, "_atomic": 0, "_drift": 0, "_package": 0, "_progress": 0,
    "": 0,
    "io": 1, "_kind": 1, "_tissue_analyzer": 1, "ngff": 1, "segment": 1, "topology": 1,
    "track": 1, "lineage": 1, "stats": 1, "models": 1, "compare": 1, "synthetic": 1,
    "vertex": 1,
    "figures": 2, "exchange": 2, "report": 3, "pipeline": 3, "cli": 4, "__main__": 4,
    "napari_plugin": 4,
}


def _modname(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _resolve(mod: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """``{module: {segtopo modules it imports}}`` (``from pkg import sub`` names ``pkg.sub``)."""
    graph = defaultdict(set)
    for mod, path in modules.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(mod, is_pkg, node)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                           for a in node.names]
            for t in targets:
                while t and t not in modules:  # segtopo.x.y where y is a name in x
                    t = t.rpartition(".")[0]
                if t.startswith("segtopo") and t != mod:
                    graph[mod].add(t)
    return graph


def _floor(mod: str) -> int:
    parts = mod.split(".")
    key = parts[1] if len(parts) > 1 else ""
    if key not in FLOORS:
        raise SystemExit(f"import_graph.py: segtopo.{key} has no floor; add it to FLOORS")
    return FLOORS[key]


def _stage(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "segtopo"


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):  # Tarjan, recursive (the graph is small)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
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

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def main() -> int:
    modules = {_modname(p): p for p in sorted(PKG.rglob("*.py"))}
    graph = imports(modules)
    problems = []
    module_graph = {}
    for mod, targets in graph.items():
        kept = set()
        for t in targets:
            own_pkg = modules[mod].name == "__init__.py" and t.startswith(mod + ".")
            if own_pkg:
                continue  # a package's public face re-exporting its submodules
            if mod.startswith(t + ".") and modules[t].name == "__init__.py":
                if t != "segtopo":  # `from segtopo import __version__` is the ground floor
                    problems.append(f"arrow up: {mod} imports its package {t}")
            if _floor(t) > _floor(mod):
                problems.append(f"arrow up: {mod} (floor {_floor(mod)}) imports {t} "
                                f"(floor {_floor(t)})")
            kept.add(t)
        module_graph[mod] = kept
    for comp in _cycles(module_graph):
        problems.append("cycle: " + " <-> ".join(comp))
    stages = defaultdict(set)
    for mod, targets in module_graph.items():
        for t in targets:
            if _stage(t) != _stage(mod):
                stages[_stage(mod)].add(_stage(t))
    for comp in _cycles(stages):
        problems.append("stage cycle: " + " <-> ".join(comp))
    print(f"{len(modules)} modules, {sum(map(len, module_graph.values()))} arrows")
    for s in sorted(stages):
        print(f"  {s} -> {', '.join(sorted(stages[s]))}")
    for p in problems:
        print(p)
    print("no cycle, no arrow up" if not problems else f"{len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
