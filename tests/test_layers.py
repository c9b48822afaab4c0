"""The import graph of correlator/, guidance/ and edl/ keeps its layers and has no cycles.

Every import counts, read with ``ast`` from the sources (nothing is imported): module-level ones, those inside
functions and ``if TYPE_CHECKING:`` blocks, relative ones, and ``importlib.import_module("...")`` /
``__import__("...")`` calls with a string literal.

Rules:
- no cycle between modules (an edge is "module A names module B in an import");
- ``correlator`` and ``guidance`` are below all of ``edl`` and independent: neither imports ``edl`` nor the other;
- ``edl``'s layers, bottom to top: ``edl.errors`` < ``edl.config`` < ``edl.terrain`` < ``edl.truth`` <
  ``edl.avionics`` < ``edl.harness`` < ``edl.ground`` < ``edl.mission`` < ``edl.cli``. A module imports
  only its own layer (modules of one layer folder import each other) or lower ones. ``edl/__init__.py`` is
  exempt (it sets the GL defaults and imports nothing of the project);
- every import of a project module names a module that exists.
"""

from __future__ import annotations

import ast
import itertools
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("correlator", "guidance", "edl")
EDL_LAYERS = (
    "edl.errors",
    "edl.config",
    "edl.terrain",
    "edl.truth",
    "edl.avionics",
    "edl.harness",
    "edl.ground",
    "edl.mission",
    "edl.cli",
)
EXEMPT = {"edl"}  # edl/__init__.py


@dataclass(frozen=True)
class Import:
    importer: str
    target: str  # the project module it resolves to ("" when the name resolves to none)
    name: str  # the dotted name as written (relative imports resolved)
    line: int

    def __str__(self) -> str:
        return f"{self.importer} (line {self.line}) imports {self.name}"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if "__pycache__" not in path.parts:
                out[_module_name(path)] = path
    return out


MODULES = _modules()


def _is_package(mod: str) -> bool:
    return MODULES[mod].name == "__init__.py"


def _resolve_relative(importer: str, module: str | None, level: int) -> str:
    base = importer.split(".")
    if not _is_package(importer):
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join([*base, module] if module else base)


def _in_project(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _literal(node: ast.AST) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def _imports_of(mod: str) -> list[Import]:
    tree = ast.parse(MODULES[mod].read_text(), filename=str(MODULES[mod]))
    found: list[tuple[str, int]] = []  # (dotted module name, line)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve_relative(mod, node.module, node.level) if node.level else node.module
            # ``from pkg import name``: an edge to the submodule pkg.name where one exists, else to pkg
            # (as ``import pkg.sub`` is an edge to pkg.sub alone, not to pkg as well)
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES]
            found += [(s, node.lineno) for s in subs]
            if len(subs) < len(node.names):
                found.append((base, node.lineno))
        elif isinstance(node, ast.Call) and node.args:
            f = node.func
            fname = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
            if fname not in ("import_module", "__import__"):
                continue
            name = _literal(node.args[0])
            if name is None:
                continue
            if name.startswith("."):
                pkg = _literal(node.args[1]) if len(node.args) > 1 else None
                pkg = pkg or next((_literal(k.value) for k in node.keywords if k.arg == "package"), None)
                if pkg is None:
                    continue
                level = len(name) - len(name.lstrip("."))
                name = ".".join([*pkg.split(".")[: len(pkg.split(".")) - (level - 1)], name.lstrip(".")])
            found.append((name, node.lineno))
    out = []
    for name, line in found:
        if _in_project(name):
            target = name if name in MODULES else ""  # "": the name is no module of the project
            out.append(Import(mod, target, name, line))
    return out


IMPORTS = [imp for mod in MODULES for imp in _imports_of(mod)]
EDGES = [imp for imp in IMPORTS if imp.target and imp.target != imp.importer]


def _layer(mod: str) -> int | None:
    for i, prefix in enumerate(EDL_LAYERS):
        if mod == prefix or mod.startswith(prefix + "."):
            return i
    return None


def test_the_walk_sees_the_project():
    assert {"edl.errors", "edl.mission", "edl.cli", "correlator", "guidance"} <= set(MODULES)
    assert len(EDGES) > 100
    # function-local imports are part of the graph (edl.cli imports its subcommands lazily)
    assert any(e.importer.startswith("edl.cli") and e.target.startswith("edl.harness") for e in EDGES)


def test_every_project_import_resolves():
    missing = sorted({str(imp) for imp in IMPORTS if not imp.target})
    assert not missing, "imports of project modules that do not exist:\n  " + "\n  ".join(missing)


def _cycles(edges: list[Import]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as one cycle in it."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for e in edges:
        graph[e.importer].add(e.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[set[str]] = []
    counter = 0

    def strong(v: str) -> None:  # iterative Tarjan (the graph is deep enough for recursion to matter)
        nonlocal counter
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on.add(v)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.add(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        comps.append(comp)
            elif nxt not in index:
                index[nxt] = low[nxt] = counter
                counter += 1
                stack.append(nxt)
                on.add(nxt)
                work.append((nxt, iter(sorted(graph[nxt]))))
            elif nxt in on:
                low[node] = min(low[node], index[nxt])

    for v in sorted(graph):
        if v not in index:
            strong(v)
    cycles = []
    for comp in comps:  # one concrete cycle through the component's smallest module (BFS inside comp)
        start = min(comp)
        prev: dict[str, str] = {}
        frontier, seen, end = [start], {start}, None
        while frontier and end is None:
            nxt_frontier = []
            for u in frontier:
                for w in sorted(graph[u] & comp):
                    if w == start:
                        end = u
                        break
                    if w not in seen:
                        seen.add(w)
                        prev[w] = u
                        nxt_frontier.append(w)
                if end is not None:
                    break
            frontier = nxt_frontier
        path = [end]
        while path[-1] != start:
            path.append(prev[path[-1]])
        cycles.append([*reversed(path), start])
    return cycles


def _where(a: str, b: str) -> str:
    lines = sorted({e.line for e in EDGES if e.importer == a and e.target == b})
    return f"{a} -> {b} (line {', '.join(map(str, lines))})"


def test_no_import_cycles():
    cycles = _cycles(EDGES)
    report = [" ; ".join(_where(a, b) for a, b in itertools.pairwise(c)) for c in cycles]
    assert not cycles, f"{len(cycles)} import cycle(s):\n  " + "\n  ".join(report)


@pytest.mark.parametrize(
    ("pkg", "forbidden"), [("correlator", ("edl", "guidance")), ("guidance", ("edl", "correlator"))]
)
def test_correlator_and_guidance_stand_alone(pkg, forbidden):
    bad = sorted(
        str(e) for e in IMPORTS if e.importer.split(".")[0] == pkg and e.name.split(".")[0] in forbidden
    )
    assert not bad, f"{pkg} must not import {' or '.join(forbidden)}:\n  " + "\n  ".join(bad)


def test_every_edl_module_is_in_a_layer():
    stray = sorted(m for m in MODULES if m.startswith("edl.") and _layer(m) is None)
    assert not stray, f"edl modules outside the layers {EDL_LAYERS}: {stray}"


def test_edl_imports_only_its_own_or_lower_layers():
    bad = []
    for e in EDGES:
        if e.importer in EXEMPT or not e.importer.startswith("edl."):
            continue
        lo, hi = _layer(e.importer), _layer(e.target)
        if lo is not None and hi is not None and hi > lo:
            bad.append(f"{e} ({EDL_LAYERS[lo]} -> higher layer {EDL_LAYERS[hi]})")
    bad = sorted(set(bad))
    assert not bad, f"{len(bad)} import(s) of a higher layer:\n  " + "\n  ".join(bad)
