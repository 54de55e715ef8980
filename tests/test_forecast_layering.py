"""The forecast's layering (docs/forecast.md, "Layering"): ``ksztri_infer.forecast`` imports
the estimator, theory, flatsky and top-level modules, the foregrounds' Poisson model, the
sky's population models (with the CMB table and the sky config they are built from) and the
ILC — nothing from measure/, inference/, demo/ or commands/ (read from the source, and
checked at run time)."""

import ast
import subprocess
import sys
from pathlib import Path

import ksztri_infer

ROOT = Path(ksztri_infer.__file__).parent
FORECAST = ROOT / "forecast"
#: packages the forecast may use as a whole
PACKAGES = {"forecast", "estimator", "theory", "flatsky"}
#: single modules of other packages the forecast may use
MODULES = {"foregrounds.poisson", "preprocess.ilc", "sky.populations", "sky.sources", "sky.tsz",
           "sky.cmb", "sky.schema"}
FORBIDDEN = {"measure", "inference", "demo", "commands", "cli"}


def _is_module(parts) -> bool:
    p = ROOT.joinpath(*parts)
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _imported(path: Path) -> set:
    """Dotted names (relative to ksztri_infer) of the package modules ``path`` imports."""
    pkg = list(path.relative_to(ROOT).parent.parts)
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            module = node.module.split(".") if node.module else []
            if node.level:
                parts = pkg[: len(pkg) - (node.level - 1)] + module
            elif module[:1] == ["ksztri_infer"]:
                parts = module[1:]
            else:
                continue
            out.update(_targets(parts, node.names))
        elif isinstance(node, ast.Import):
            out.update(".".join(a.name.split(".")[1:]) for a in node.names
                       if a.name.startswith("ksztri_infer."))
    return out


def _targets(parts, names) -> set:
    """``from parts import names``: the submodules named, else the module ``parts``."""
    subs = {".".join(parts + [a.name]) for a in names if _is_module(parts + [a.name])}
    return subs or {".".join(parts)}


def _allowed(name: str) -> bool:
    top = name.split(".")[0]
    if top in PACKAGES or name in MODULES:
        return True
    return "." not in name and (ROOT / f"{name}.py").is_file() and name not in FORBIDDEN


def test_forecast_imports_only_its_allowed_layers():
    bad = {}
    for path in sorted(FORECAST.rglob("*.py")):
        wrong = sorted(n for n in _imported(path) if not _allowed(n))
        if wrong:
            bad[path.name] = wrong
    assert not bad, bad


def test_forecast_loads_no_measurement_inference_demo_or_command_module():
    code = ("import sys, ksztri_infer.forecast.fisher, ksztri_infer.forecast.table, "
            "ksztri_infer.forecast.validation\n"
            f"bad = sorted(m for m in sys.modules if m.split('.')[:2] in "
            f"[['ksztri_infer', x] for x in {sorted(FORBIDDEN)!r}])\n"
            "print(bad)\nsys.exit(1 if bad else 0)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
