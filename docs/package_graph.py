"""The package graph of ``freeshell_fab``: which part imports which, drawn as text.

A part is a subpackage (``plate/``) or a top-level module (``layout.py``); an arrow A -> B means
some file of A imports B, at the top of the file or inside a function (a deferred import is still
a dependency). Parts are drawn in floors: a part stands above everything it imports, floor 1
imports no other part. Only the standard library is used, so it runs on a fresh clone.

Run it from the repository root::

    python docs/package_graph.py > docs/package-graph.txt

Example
-------
>>> graph = import_graph(Path("freeshell_fab"))
>>> "plate" in graph["pipeline"]
True
>>> find_cycle(graph) is None
True
"""

from __future__ import annotations

import ast
import sys
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

PACKAGE = "freeshell_fab"


def part_of(module: str) -> str | None:
    """``freeshell_fab.plate.split`` -> ``plate``; ``freeshell_fab`` itself -> ``__init__``;
    a module outside the package (``numpy``, ``hardware_mocks``) -> None."""
    names = module.split(".")
    if names[0] != PACKAGE:
        return None
    return names[1] if len(names) > 1 else "__init__"


def _imports(path: Path, package: Path) -> set[str]:
    """Every ``freeshell_fab`` module that the file at ``path`` imports (relative imports resolved)."""
    own = ".".join((PACKAGE, *path.relative_to(package).with_suffix("").parts))
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # from . import x / from ..plate import y: relative to the file's package
                here = own.split(".")[:-1]  # the file's package (an __init__.py's own)
                base = here[: len(here) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)  # ``from freeshell_fab import plate``
    return found


def import_graph(package: Path) -> dict[str, set[str]]:
    """Part -> the other parts it imports, for the package folder ``package``; ``__version__``
    taken from the package's ``__init__`` is no arrow (it is a constant, not a stage)."""
    graph: dict[str, set[str]] = {}
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        part = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        targets = graph.setdefault(part, set())
        for module in _imports(path, package):
            other = part_of(module)
            if other not in (None, part, "__init__") and ((package / other).is_dir() or (package / f"{other}.py").is_file()):
                targets.add(other)
    for entry in ("__init__", "__main__"):  # the package's face and ``python -m``: no stages of their own
        graph.pop(entry, None)
        for targets in graph.values():
            targets.discard(entry)
    return graph


def file_loops(package: Path) -> list[list[str]]:
    """The files of ``package`` that import each other in a loop (deferred imports included), one
    sorted list of paths (relative to ``package``) per loop: the strongly connected components of
    the file graph with more than one file."""
    modules = {".".join((PACKAGE, *p.relative_to(package).with_suffix("").parts)).removesuffix(".__init__"): p
               for p in sorted(package.rglob("*.py"))}
    edges = {name: {m for m in _imports(path, package) if m in modules and m != name} for name, path in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    loops = []

    def visit(name: str) -> None:  # Tarjan's algorithm; the package is a few hundred files deep at most
        index[name] = low[name] = len(index)
        stack.append(name)
        for other in edges[name]:
            if other not in index:
                visit(other)
                low[name] = min(low[name], low[other])
            elif other in stack:
                low[name] = min(low[name], index[other])
        if low[name] == index[name]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == name:
                    break
            if len(component) > 1:
                loops.append(sorted(str(modules[m].relative_to(package)) for m in component))

    for name in sorted(edges):
        if name not in index:
            visit(name)
    return sorted(loops)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as a list of parts (first == last), or None when there is none."""
    try:
        tuple(TopologicalSorter(graph).static_order())
    except CycleError as error:
        return list(error.args[1])
    return None


def floors(graph: dict[str, set[str]]) -> dict[str, int]:
    """Each part's floor: 1 + the highest floor among the parts it imports (1 for none). Needs an
    acyclic graph."""
    floor: dict[str, int] = {}
    for part in TopologicalSorter(graph).static_order():
        floor[part] = 1 + max((floor[other] for other in graph.get(part, ())), default=0)
    return floor


def render(graph: dict[str, set[str]], package: Path) -> str:
    """The graph as text, top floor first: ``floor N  part (lines)  -> imports``."""
    cycle = find_cycle(graph)
    if cycle is not None:
        return f"import cycle: {' -> '.join(cycle)}\n" + "".join(
            f"{part} -> {', '.join(sorted(targets))}\n" for part, targets in sorted(graph.items()))
    floor = floors(graph)

    def lines(part: str) -> int:
        folder = package / part
        files = folder.rglob("*.py") if folder.is_dir() else [package / f"{part}.py"]
        return sum(len(f.read_text(encoding="utf-8").splitlines()) for f in files)

    width = max(len(f"{p}/" if (package / p).is_dir() else f"{p}.py") for p in graph)
    rows = []
    for part in sorted(graph, key=lambda p: (-floor[p], p)):
        name = f"{part}/" if (package / part).is_dir() else f"{part}.py"
        targets = sorted(graph[part], key=lambda p: (-floor[p], p))
        rows.append(f"floor {floor[part]:>2}  {name:<{width}}  {lines(part):>5} lines"
                    + (f"  -> {', '.join(targets)}" if targets else ""))
    return "\n".join(rows) + "\n"


def main(argv: list[str]) -> int:
    """Print the graph of the package folder ``argv[1]`` (default: this checkout's), then the file
    loops inside its parts; exit 1 when the parts import each other in a cycle."""
    package = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parents[1] / PACKAGE
    graph = import_graph(package)
    sys.stdout.write(render(graph, package))
    loops = file_loops(package)
    sys.stdout.write(f"\nfiles that import each other inside a part: {len(loops)}\n"
                     + "".join(f"  {' <-> '.join(loop)}\n" for loop in loops))
    return 1 if find_cycle(graph) else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
