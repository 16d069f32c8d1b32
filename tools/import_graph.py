"""The package's import graph, read from its files (no module is imported): its circles and
the imports that go from a lower layer to a higher one.

    python tools/import_graph.py            # the circles' counts, and the upward imports
    python tools/import_graph.py --cycles   # every circle, module by module

Every ``import`` and ``from ... import`` of a file counts, wherever it is (at the top, inside a
function, under ``if TYPE_CHECKING``), as an edge to the package's module it names
(``from mixfs_torch.analysis import navigation`` names ``mixfs_torch.analysis.navigation``);
importing a module also runs its parent packages' ``__init__``, which is not counted as an edge
of its own. A circle is a set of modules each reachable from the others (a strongly connected
component of more than one module); ``elementary`` counts the distinct simple cycles through
them (Johnson's algorithm, stopped at ``LIMIT``).
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "mixfs_torch"
LIMIT = 100_000  # elementary cycles counted at most


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the package by its dotted name (a package by its own name)."""
    found = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        found[".".join(parts)] = path
    return found


def imported(path: Path, name: str, known: set[str]) -> Iterator[tuple[str, int]]:
    """The package's modules that the file ``path`` (module ``name``) imports, each with the
    line of the import."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield from _known(alias.name, known, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # a relative import
                up = package.split(".")
                up = up[:len(up) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                if full in known:  # a submodule
                    yield full, node.lineno
                else:
                    yield from _known(base, known, node.lineno)


def _known(dotted: str, known: set[str], line: int) -> Iterator[tuple[str, int]]:
    # the module itself, or its nearest parent that is one of the package's
    while dotted and dotted not in known:
        dotted = dotted.rpartition(".")[0]
    if dotted.startswith(PACKAGE):
        yield dotted, line


def graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    """``{module: {imported module: line}}`` over the package's modules."""
    found = modules(root)
    known = set(found)
    edges: dict[str, dict[str, int]] = {}
    for name, path in found.items():
        out = edges.setdefault(name, {})
        for target, line in imported(path, name, known):
            if target != name:
                out.setdefault(target, line)
    return edges


def circles(edges: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    sys.setrecursionlimit(10_000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


def elementary(edges: dict[str, dict[str, int]], limit: int = LIMIT) -> list[list[str]]:
    """The simple cycles of the graph (each from its least module), at most ``limit``."""
    order = sorted(edges)
    cycles: list[list[str]] = []
    for n, start in enumerate(order):
        allowed = set(order[n:])
        path, todo = [start], [iter(sorted(w for w in edges[start] if w in allowed))]
        seen = {start}
        while todo and len(cycles) < limit:
            nxt = next(todo[-1], None)
            if nxt is None:
                todo.pop()
                seen.discard(path.pop())
            elif nxt == start:
                cycles.append(list(path))
            elif nxt not in seen:
                path.append(nxt)
                seen.add(nxt)
                todo.append(iter(sorted(w for w in edges.get(nxt, {}) if w in allowed)))
    return cycles


#: the layers, lowest first: a module may import its own layer and the ones below it. What a
#: config is (its names, rules and checks) lies below the tasks and the learner ("low": every
#: module no other layer names); the package itself (``mixfs_torch/__init__.py``, which
#: registers what importing it must) stands outside the layers.
LAYERS = (
    ("config", ("mixfs_torch.identity", "mixfs_torch.choices", "mixfs_torch.rules",
                "mixfs_torch.schema", "mixfs_torch.options", "mixfs_torch.config",
                "mixfs_torch.refusals", "mixfs_torch.preflight", "mixfs_torch.cli")),
    ("low", None),
    ("drawing", ("mixfs_torch.drawing",)),
    ("jobs", ("mixfs_torch.experiments", "mixfs_torch.accuracy", "mixfs_torch.control",
              "mixfs_torch.navigate", "mixfs_torch.app")),
    ("analysis", ("mixfs_torch.analysis",)),
)


def layer(module: str) -> int | None:
    """The index of ``module``'s layer in ``LAYERS``; None for the package itself."""
    if module == PACKAGE:
        return None
    for n, (_, prefixes) in enumerate(LAYERS):
        if prefixes and any(module == p or module.startswith(p + ".") for p in prefixes):
            return n
    return next(n for n, (_, prefixes) in enumerate(LAYERS) if prefixes is None)


def upward(edges: dict[str, dict[str, int]]) -> list[tuple[str, str, int]]:
    """The imports from a lower layer to a higher one: ``(module, imported, line)``."""
    return sorted((m, t, line) for m, out in edges.items() for t, line in out.items()
                  if layer(m) is not None and layer(t) is not None and layer(t) > layer(m))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", action="store_true", help="list every elementary cycle")
    args = parser.parse_args(argv)
    edges = graph()
    found = circles(edges)
    simple = elementary(edges)
    print(f"{len(edges)} modules, {sum(map(len, edges.values()))} imports; "
          f"{len(found)} circles (strongly connected components) holding "
          f"{sum(map(len, found))} modules; {len(simple)}"
          f"{'+' if len(simple) >= LIMIT else ''} elementary cycles")
    for part in found:
        print(f"  circle of {len(part)}: {', '.join(part)}")
    if args.cycles:
        for cycle in simple:
            print("  " + " -> ".join([*cycle, cycle[0]]))
    up = upward(edges)
    print(f"{len(up)} imports from a lower layer to a higher one "
          f"({' < '.join(name for name, _ in LAYERS)})")
    for m, t, line in up:
        print(f"  {m} (line {line}) imports {t}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
