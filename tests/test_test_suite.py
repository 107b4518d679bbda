"""The test suite's own layout rules (issue #15), checked on the source of every tests/ module.

* no module under tests/ imports a test module (``tests.test_*``, ``tests.<stage>.test_*``): what
  tests share lives in ``tests/helpers/``;
* a hypothesis test (``@given``) rejects uninteresting inputs with ``assume``, never with an
  early ``return`` (which hypothesis counts as a passing example, hiding how few are tested).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.helpers.paths import ROOT

TESTS = ROOT / "tests"
MODULES = sorted(p for p in TESTS.rglob("*.py") if "node_modules" not in p.parts)


def _relative(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _imported_modules(tree: ast.Module) -> list[tuple[int, str]]:
    """(line, dotted name) of every import, ``from tests import test_x`` giving ``tests.test_x``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return found


def _is_test_module(dotted: str) -> bool:
    """``tests.test_x``, ``tests.<stage>.test_x`` or anything inside them."""
    parts = dotted.split(".")
    return parts[0] == "tests" and any(part.startswith("test_") for part in parts[1:])


def _is_given(decorator: ast.expr) -> bool:
    call = decorator.func if isinstance(decorator, ast.Call) else decorator
    return (isinstance(call, ast.Name) and call.id == "given") or (
        isinstance(call, ast.Attribute) and call.attr == "given"
    )


def _early_returns(function: ast.FunctionDef | ast.AsyncFunctionDef) -> list[int]:
    """Lines of ``return`` statements of ``function`` itself (not of nested functions or
    classes) other than its last statement."""
    lines = []
    pending: list[ast.AST] = list(function.body)
    while pending:
        node = pending.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda):
            continue
        if isinstance(node, ast.Return) and node is not function.body[-1]:
            lines.append(node.lineno)
        pending.extend(ast.iter_child_nodes(node))
    return sorted(lines)


@pytest.mark.parametrize("path", MODULES, ids=_relative)
def test_no_module_imports_a_test_module(path):
    tree = ast.parse(path.read_text(), str(path))
    offending = [
        f"line {line}: {name}" for line, name in _imported_modules(tree) if _is_test_module(name)
    ]
    assert not offending, f"{_relative(path)} imports test modules: {offending} (share via helpers)"


@pytest.mark.parametrize("path", MODULES, ids=_relative)
def test_hypothesis_tests_use_assume_not_an_early_return(path):
    tree = ast.parse(path.read_text(), str(path))
    offending = [
        f"{node.name} line {line}"
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and any(_is_given(d) for d in node.decorator_list)
        for line in _early_returns(node)
    ]
    assert not offending, f"{_relative(path)}: early return in a @given test: {offending}"
