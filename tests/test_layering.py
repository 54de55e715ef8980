"""The package's import layering: no upward imports and no cycles (read from the source)."""

import ast
from pathlib import Path

import ksztri_infer

ROOT = Path(ksztri_infer.__file__).parent
#: top-level modules that any layer may import (they import only flatsky and each other)
NEUTRAL = {"__init__", "config", "conventions", "seeding", "seds", "instruments", "profiles", "harmonic"}
#: the physics layers: each may import flatsky, the neutral modules and itself only
PHYSICS = {"sky", "preprocess", "estimator", "theory"}


def _unit(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    return rel.parts[0]


def _is_unit(name: str) -> bool:
    return (ROOT / name).is_dir() or (ROOT / f"{name}.py").is_file()


def _imports(path: Path) -> set:
    """Top-level units of ksztri_infer that ``path`` imports (also inside functions)."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = path.relative_to(ROOT).parent.parts
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(pkg[: len(pkg) - (node.level - 1)]) if node.level > 1 else list(pkg)
                parts = base + (node.module.split(".") if node.module else [])
                if not parts:  # "from . import x" at the top level
                    parts = [a.name for a in node.names]
            elif node.module and node.module.startswith("ksztri_infer"):
                parts = node.module.split(".")[1:] or [a.name for a in node.names]
            else:
                continue
            out.add(parts[0] if _is_unit(parts[0]) else "__init__")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("ksztri_infer."):
                    out.add(a.name.split(".")[1])
    return out


def _graph() -> dict:
    g = {}
    for path in ROOT.rglob("*.py"):
        u = _unit(path)
        g.setdefault(u, set()).update(_imports(path) - {u})
    return g


def test_flatsky_imports_nothing_of_the_package():
    assert _graph()["flatsky"] == set()


def test_neutral_modules_import_only_flatsky_and_each_other():
    g = _graph()
    for u in NEUTRAL:
        bad = g.get(u, set()) - NEUTRAL - {"flatsky"}
        assert not bad, f"{u} imports {sorted(bad)}"


def test_physics_layers_import_only_flatsky_and_neutral_modules():
    g = _graph()
    for u in PHYSICS:
        bad = g.get(u, set()) - NEUTRAL - {"flatsky"}
        assert not bad, f"{u} imports {sorted(bad)}"


def test_library_does_not_import_the_commands_or_the_cli():
    g = _graph()
    for u, deps in g.items():
        if u not in ("cli", "commands"):
            assert not deps & {"cli", "commands"}, u


def test_no_cycles_between_units():
    g = _graph()
    state = {}

    def visit(u, stack):
        state[u] = 1
        for v in g.get(u, ()):
            if state.get(v) == 1:
                raise AssertionError(f"import cycle: {' -> '.join(stack + [u, v])}")
            if v not in state:
                visit(v, stack + [u])
        state[u] = 2

    for u in list(g):
        if u not in state:
            visit(u, [])
