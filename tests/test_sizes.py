"""Sizes of the package code (docs/architecture.md, "Sizes"), read from the source with ``ast``.

Package code is ``ksztri_infer/`` and ``benchmarks/`` (not the tests, not ``scripts/``):
no module over 450 lines, no function over 80 lines (from its ``def`` line to its last
line, docstring included; decorators not counted), no function with more than 10
parameters besides ``self``/``cls`` (positional-only, positional, keyword-only, ``*args``
and ``**kwargs`` all count). Nested functions and methods are functions too.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SOURCES = (REPO / "ksztri_infer", REPO / "benchmarks")
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 80
MAX_PARAMETERS = 10


def _files():
    for src in SOURCES:
        yield from sorted(src.rglob("*.py"))


def _rel(path: Path) -> str:
    return path.relative_to(REPO).as_posix()


@cache
def _functions() -> tuple:
    """(path, function node) of every ``def`` and ``async def`` of the package code."""
    return tuple((path, node) for path in _files()
                 for node in ast.walk(ast.parse(path.read_text(), str(path)))
                 if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)))


def n_parameters(fn: ast.FunctionDef) -> int:
    """Parameters of ``fn``, a leading ``self`` or ``cls`` not counted."""
    a = fn.args
    positional = [*a.posonlyargs, *a.args]
    n = len(positional) + len(a.kwonlyargs) + (a.vararg is not None) + (a.kwarg is not None)
    return n - (bool(positional) and positional[0].arg in ("self", "cls"))


def test_the_scan_reads_the_package():
    assert len(list(_files())) > 50
    assert any(fn.name == "run_measurement" for _, fn in _functions())


def test_no_module_over_450_lines():
    bad = []
    for path in _files():
        n = len(path.read_text().splitlines())
        if n > MAX_MODULE_LINES:
            bad.append(f"{_rel(path)}:1 {n} lines")
    assert not bad, f"modules over {MAX_MODULE_LINES} lines:\n" + "\n".join(bad)


def test_no_function_over_80_lines():
    bad = []
    for path, fn in _functions():
        n = fn.end_lineno - fn.lineno + 1
        if n > MAX_FUNCTION_LINES:
            bad.append(f"{_rel(path)}:{fn.lineno} {fn.name}: {n} lines")
    assert not bad, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(bad)


def test_no_function_with_more_than_10_parameters():
    bad = []
    for path, fn in _functions():
        n = n_parameters(fn)
        if n > MAX_PARAMETERS:
            bad.append(f"{_rel(path)}:{fn.lineno} {fn.name}: {n} parameters")
    head = f"functions with more than {MAX_PARAMETERS} parameters (besides self/cls):\n"
    assert not bad, head + "\n".join(bad)


def test_the_parameter_count():
    fn = ast.parse("def f(self, a, /, b, *c, d, e=1, **f): pass").body[0]
    assert n_parameters(fn) == 6
    fn = ast.parse("def g(x, *, y): pass").body[0]
    assert n_parameters(fn) == 2
