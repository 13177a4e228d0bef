"""The static import graph of pcavoid and pcavoid_cli: every import, lazy ones (inside functions)
and ``TYPE_CHECKING`` ones included, read from the source with :mod:`ast` (nothing is imported).

Used by tests/test_layers.py, which checks the stage order of :data:`LAYERS` and that the graph
has no cycle, and by hand::

    python bench/import_graph.py            # the cycles and the imports that run up the layers
    python bench/import_graph.py --edges    # every module's imports

Each layer may import its own layer and those before it, never one after it; and no set of
modules may import each other round in a cycle, whatever their layers.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Final

REPO: Final = Path(__file__).resolve().parents[1]
#: The packages read, and where their source is.
ROOTS: Final = {"pcavoid": REPO / "pcavoid", "pcavoid_cli": REPO / "cli" / "pcavoid_cli"}

#: The stages in import order, lowest first: a module's layer is that of the longest prefix
#: listed here. The package root ``pcavoid`` (its lazy public names) sits with the API.
LAYERS: Final[tuple[tuple[str, ...], ...]] = (
    ("pcavoid._version", "pcavoid.errors", "pcavoid.text", "pcavoid.signals", "pcavoid.data"),
    ("pcavoid.core",),
    ("pcavoid.sim",),
    ("pcavoid.mapping",),
    ("pcavoid.io",),
    ("pcavoid.frames",),
    ("pcavoid.outputs",),
    ("pcavoid.runs",),
    ("pcavoid.jobs",),
    ("pcavoid.studies",),
    ("pcavoid.reports",),
    ("pcavoid.api", "pcavoid"),
    ("pcavoid_cli",),
)


@dataclass(frozen=True)
class Import:
    """One import of ``target`` by ``source``, at ``line``."""

    source: str
    target: str
    line: int


def modules(roots: Mapping[str, Path] = ROOTS) -> dict[str, Path]:
    """Every module's dotted name -> its file (a package is its ``__init__.py``)."""
    found: dict[str, Path] = {}
    for package, root in roots.items():
        for path in sorted(root.rglob("*.py")):
            parts = [package, *path.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _resolve(name: str, known: Mapping[str, Path]) -> str | None:
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def imports(known: Mapping[str, Path] | None = None) -> list[Import]:
    """Every import between the modules of ``known`` (:func:`modules` by default)."""
    known = modules() if known is None else known
    found: list[Import] = []
    for source, path in known.items():
        package = source if path.name == "__init__.py" else source.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            names: Iterable[str]
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join([*up, *([base] if base else [])])
                # `from a import b` imports the module a.b when there is one, else a
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
            else:
                continue
            for name in names:
                target = _resolve(name, known)
                if target is not None and target != source:
                    found.append(Import(source, target, node.lineno))
    return sorted(set(found), key=lambda i: (i.source, i.line, i.target))


def layer_of(module: str) -> int:
    """The index in :data:`LAYERS` of ``module``'s stage (ValueError when it has none)."""
    best, index = -1, -1
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, index = len(prefix), i
    if index < 0:
        raise ValueError(f"{module} is in no layer of LAYERS")
    return index


def upward(found: Iterable[Import]) -> list[Import]:
    """The imports of a later layer by an earlier one."""
    return [i for i in found if layer_of(i.target) > layer_of(i.source)]


def cycles(found: Iterable[Import]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm), sorted."""
    edges: dict[str, set[str]] = {}
    for i in found:
        edges.setdefault(i.source, set()).add(i.target)
        edges.setdefault(i.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(edges) + 100))
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(out)


def main(argv: list[str]) -> int:
    found = imports()
    if "--edges" in argv:
        for source in sorted({i.source for i in found}):
            print(source, "->", ", ".join(sorted({i.target for i in found if i.source == source})))
        return 0
    loops, up = cycles(found), upward(found)
    for loop in loops:
        members = set(loop)
        print(f"cycle of {len(loop)}: {', '.join(loop)}")
        for i in found:
            if i.source in members and i.target in members:
                print(f"    {i.source}:{i.line} -> {i.target}")
    for i in up:
        print(f"upward: {i.source}:{i.line} -> {i.target}")
    print(f"{len(found)} imports, {len(loops)} cycles, {len(up)} upward imports")
    return 1 if loops or up else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
