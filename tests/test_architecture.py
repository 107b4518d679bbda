"""The import graph of ``satbake/`` and ``cli/``, built from the sources: no circles, no
upward imports.

Every ``import`` and ``from ... import`` of a project module counts, at module level or inside a
function (a lazy import is still a dependency); only ``if TYPE_CHECKING:`` blocks are left out.
``from package import name`` is an edge to the submodule when ``name`` is one, else to the
package.  :data:`LAYERS` is the architecture (README "Layout", docs/decisions.md 39): a module
may import its own package and the layers below it, never one above or beside it.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.helpers.paths import ROOT

SOURCES = {"satbake": ROOT / "satbake", "satbake_cli": ROOT / "cli" / "satbake_cli"}

LAYERS = (  # lowest first; the units of one layer may not import each other
    ("satbake.errors", "satbake._version"),
    ("satbake.settings", "satbake.native", "satbake._kernels"),
    ("satbake.config", "satbake.manifest"),
    ("satbake.geometry",),
    ("satbake.source",),
    ("satbake.sat",),
    ("satbake.prefilter",),
    ("satbake.formats",),
    ("satbake.runtime",),
    ("satbake.pipeline",),
    ("satbake.check",),
    ("satbake.service",),
    ("satbake",),  # the lazy public API: its own imports are lazy (importlib), below every user
    ("satbake_cli",),
)


def _modules() -> dict[str, Path]:
    modules = {}
    for package, folder in SOURCES.items():
        for path in folder.rglob("*.py"):
            parts = (package, *path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    typing_only = {
        id(inner)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for inner in ast.walk(node)
    }
    found: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = name if path.name == "__init__.py" else name.rpartition(".")[0]
                for _ in range(node.level - 1):
                    package = package.rpartition(".")[0]
                base = f"{package}.{base}" if base else package
            submodules = {f"{base}.{a.name}" for a in node.names} & modules.keys()
            found |= submodules
            if len(submodules) < len(node.names):
                found.add(base)
    return (found & modules.keys()) - {name}


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def layer_of(module: str) -> tuple[int, str]:
    """(rank in :data:`LAYERS`, unit) of a module: the longest unit that contains it."""
    found = [
        (rank, unit)
        for rank, units in enumerate(LAYERS)
        for unit in units
        if module == unit or module.startswith(unit + ".")
    ]
    if not found:
        raise AssertionError(f"{module} is in no layer: add its package to LAYERS")
    return max(found, key=lambda item: len(item[1]))


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """Every edge to a higher layer, or to another unit of the same layer."""
    bad = []
    for module, imported in sorted(graph.items()):
        rank, unit = layer_of(module)
        for target in sorted(imported):
            target_rank, target_unit = layer_of(target)
            if target_rank > rank or (target_rank == rank and target_unit != unit):
                bad.append(f"{module} -> {target}")
    return bad


def test_the_graph_sees_the_real_imports():
    """A graph that found nothing would pass the tests below: check known edges are there."""
    graph = import_graph()
    assert {"satbake.source.faces", "satbake.source.resample", "satbake.sat.tables"} <= graph.keys()
    assert "satbake.source.resample" in graph["satbake.source.faces"]
    assert "satbake.sat.tables" in graph["satbake.sat.backends"]
    assert "satbake.service.batch" in graph["satbake_cli.bake"]


def test_the_layer_check_finds_an_upward_import():
    assert upward_imports({"satbake.geometry.cube": {"satbake.source.probe"}}) == [
        "satbake.geometry.cube -> satbake.source.probe"
    ]
    assert upward_imports({"satbake.settings": {"satbake.native"}}) == [
        "satbake.settings -> satbake.native"
    ]
    assert upward_imports({"satbake.source.probe": {"satbake.geometry.projections"}}) == []


def test_the_finder_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles():
    assert circles(import_graph()) == []


def test_no_upward_imports():
    assert upward_imports(import_graph()) == []


def test_every_module_has_a_layer_and_every_package_says_what_it_owns():
    """Each subpackage's docstring names what it owns and what it may import (README "Layout")."""
    for module in import_graph():
        layer_of(module)
    for folder in sorted(p for p in (ROOT / "satbake").iterdir() if (p / "__init__.py").is_file()):
        doc = ast.get_docstring(ast.parse((folder / "__init__.py").read_text())) or ""
        assert "May import" in doc or folder.name in ("native", "_kernels"), folder
