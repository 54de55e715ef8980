"""The package's import layering (docs/architecture.md): 0 upward imports, 0 cycles.

Read from the source with ``ast``: every ``import ksztri_infer.x`` / ``from ksztri_infer.x
import y`` and every relative import, also those inside functions, of every module of
``ksztri_infer/`` and of ``benchmarks/`` (installed as ``ksztri_infer.benchmarks``).
A *unit* is a subpackage (``measure``, ``sky`` …) or a top-level module (``config``,
``seds`` …); imports inside one unit are free.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: source folder -> dotted package name it is installed as
SOURCES = {REPO / "ksztri_infer": "ksztri_infer", REPO / "benchmarks": "ksztri_infer.benchmarks"}

#: the harmonic backends: they import nothing of the package but its atomic writers
BACKENDS = {"flatsky", "sphere"}
#: the top level of the package: the modules ``ksztri_infer/*.py`` (``__init__`` included)
#: except the CLI; any new top-level helper module joins this group by being one
TOP = "<top-level modules>"
#: the bottom layer that every library layer may import
BOTTOM = {TOP, *BACKENDS}
#: the physics layers: each stands on the bottom layer alone (none imports another)
PHYSICS = {"estimator", "sky", "theory", "preprocess"}
#: the front ends; they may import anything (still without cycles)
FRONT = {"demo", "commands", "cli"}

#: THE RULES: unit -> what it may import. An entry is a unit (a subpackage, ``TOP`` for
#: the top-level modules) or a dotted module below ``ksztri_infer`` ("preprocess.ilc"):
#: then only that module (or its submodules), not its package's ``__init__``.
ALLOWED = {
    # the package's atomic writers, its readers of user files and the mode numerics the
    # backends share (binning, field mixing, transform sizes), which import no backend
    "flatsky": {"outputs", "readers", "modes"},
    "sphere": {"outputs", "readers", "modes"},
    TOP: BOTTOM,  # the backends and each other
    "estimator": BOTTOM,
    "sky": BOTTOM,
    "theory": BOTTOM,
    "preprocess": BOTTOM,
    "measure": BOTTOM | PHYSICS,
    "foregrounds": BOTTOM | PHYSICS | {"measure"},
    "inference": {TOP, "theory"},
    "forecast": BOTTOM | {"estimator", "theory", "sky", "preprocess.ilc", "foregrounds.poisson"},
    "benchmarks": BOTTOM | PHYSICS | {"measure", "foregrounds", "inference", "forecast"},
    "demo": None,  # None: anything
    "commands": None,
    "cli": None,
}


def _modules():
    """(dotted module name, path, is_package) of every module of the package."""
    for src, pkg in SOURCES.items():
        for path in sorted(src.rglob("*.py")):
            parts = list(path.relative_to(src).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts = parts[:-1]
            yield ".".join([pkg, *parts]), path, is_pkg


MODULES = {name: (path, is_pkg) for name, path, is_pkg in _modules()}


def _resolve(target: str) -> str:
    """The longest prefix of ``target`` that is a module of the package."""
    parts = target.split(".")
    while parts and ".".join(parts) not in MODULES:
        parts.pop()
    return ".".join(parts) or target


@cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), str(path))


def _imports(name: str, path: Path, is_pkg: bool):
    """(line, imported module) of every package-internal import in one module."""
    package = name.split(".") if is_pkg else name.split(".")[:-1]
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "ksztri_infer" or a.name.startswith("ksztri_infer."):
                    yield node.lineno, _resolve(a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            elif node.module == "ksztri_infer" or (node.module or "").startswith("ksztri_infer."):
                mod = node.module
            else:
                continue
            for a in node.names:  # "from pkg import submodule" imports the submodule
                sub = f"{mod}.{a.name}"
                yield node.lineno, sub if sub in MODULES else _resolve(mod)


def _unit(module: str) -> str:
    parts = module.split(".")[1:]
    if not parts or (len(parts) == 1 and not MODULES[module][1] and parts[0] != "cli"):
        return TOP
    return parts[0]


def _node(module: str) -> str:
    """A subpackage, or a top-level module by its own name (``__init__`` for the package)."""
    parts = module.split(".")[1:]
    return parts[0] if parts else "__init__"


@cache
def _edges() -> tuple:
    """(importer, line, imported) of every import from one unit (or top-level module) to another."""
    out = set()
    for name, (path, is_pkg) in MODULES.items():
        for line, target in _imports(name, path, is_pkg):
            if target in MODULES and _node(target) != _node(name):
                out.add((name, line, target))
    return tuple(sorted(out))


def _allowed(importer: str, target: str) -> bool:
    rule = ALLOWED[_unit(importer)]
    if rule is None:
        return True
    unit, rel = _unit(target), target.split(".", 1)[-1]
    # a unit, a dotted module (and its submodules), or one top-level module by name
    return unit in rule or any(r == rel or ("." in r and rel.startswith(r + ".")) for r in rule)


def test_every_unit_has_a_rule():
    missing = sorted({_unit(m) for m in MODULES} - set(ALLOWED))
    assert not missing, f"units without a row in ALLOWED (docs/architecture.md): {missing}"


def test_no_upward_imports():
    bad = [f"{a}:{line} -> {b}" for a, line, b in _edges()
           if _unit(a) in ALLOWED and not _allowed(a, b)]
    assert not bad, f"{len(bad)} imports break the layering (docs/architecture.md):\n" + "\n".join(bad)


def test_no_cycles_between_units():
    graph = {}
    for a, _, b in _edges():
        graph.setdefault(_node(a), set()).add(_node(b))
    cycles, state = [], {}

    def visit(u, stack):
        state[u] = 1
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                cycles.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v, stack + [v])
        state[u] = 2

    for u in sorted(graph):
        if u not in state:
            visit(u, [u])
    pairs = {(c[i], c[i + 1]) for c in cycles for i in range(len(c) - 1)}
    detail = [f"{a}:{line} -> {b}" for a, line, b in _edges() if (_node(a), _node(b)) in pairs]
    assert not cycles, "import cycles between units:\n" + "\n".join(
        [" -> ".join(c) for c in cycles] + detail)


def test_no_unit_imports_another_units_private_names():
    """``from ..measure.pipeline import _estimator``: a private name used across units."""
    bad = []
    for name, (path, is_pkg) in MODULES.items():
        package = name.split(".") if is_pkg else name.split(".")[:-1]
        for node in ast.walk(_tree(path)):
            if not isinstance(node, ast.ImportFrom) or not (node.level or (node.module or "").startswith(
                    "ksztri_infer")):
                continue
            base = package[: len(package) - (node.level - 1)] if node.level else []
            mod = _resolve(".".join(base + ([node.module] if node.module else [])))
            if mod in MODULES and _node(mod) != _node(name):
                bad += [f"{name}:{node.lineno} -> {mod}.{a.name}" for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
    assert not bad, "private names imported across units (make them public):\n" + "\n".join(bad)


def test_the_scan_sees_the_known_imports():
    """Guards the scanner itself: a relative, an absolute and a function-level import."""
    edges = {(a, b) for a, _, b in _edges()}
    assert ("ksztri_infer.measure.preparation", "ksztri_infer.estimator") in edges
    assert ("ksztri_infer.cli", "ksztri_infer") in edges
    assert ("ksztri_infer.benchmarks.core", "ksztri_infer.estimator") in edges
    assert any(a.startswith("ksztri_infer.forecast.") and b.startswith("ksztri_infer.sky.") for a, b in edges)
