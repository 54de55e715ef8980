"""Each piece of physics and each output convention is written once (issue: "physics once").

Read from the source with ``ast``: the definitions and the calls that would betray a second
copy. A failure names the module and line of every copy.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SOURCES = [REPO / "ksztri_infer", REPO / "benchmarks"]


@cache
def _trees() -> dict:
    return {p.relative_to(REPO).as_posix(): ast.parse(p.read_text(), str(p))
            for src in SOURCES for p in sorted(src.rglob("*.py"))}


def _definitions(name: str) -> list:
    """Where a function or class called ``name`` is defined."""
    return [f"{path}:{node.lineno}" for path, tree in _trees().items() for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and node.name == name]


def _assignments(name: str) -> list:
    """Where a module-level constant ``name`` is assigned."""
    return [f"{path}:{node.lineno}" for path, tree in _trees().items() for node in tree.body
            if isinstance(node, (ast.Assign, ast.AnnAssign))
            and any(isinstance(t, ast.Name) and t.id == name
                    for t in (node.targets if isinstance(node, ast.Assign) else [node.target]))]


def _call_name(node: ast.Call) -> str | None:
    f = node.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None


def _calls(name: str, outside: tuple = ()) -> list:
    """Where ``name(...)`` (a function or method of that name) is called, outside the given
    path prefixes."""
    return [f"{path}:{node.lineno}" for path, tree in _trees().items() if not path.startswith(outside)
            for node in ast.walk(tree) if isinstance(node, ast.Call) and _call_name(node) == name]


def _keyword_uses(keyword: str, value: str, outside: tuple = ()) -> list:
    return [f"{path}:{node.lineno}" for path, tree in _trees().items() if not path.startswith(outside)
            for node in ast.walk(tree) if isinstance(node, ast.Call)
            for kw in node.keywords if kw.arg == keyword and isinstance(kw.value, ast.Constant)
            and kw.value.value == value]


def _module_functions(name: str) -> list:
    """Where a module-level function called ``name`` is defined."""
    return [f"{path}:{node.lineno}" for path, tree in _trees().items() for node in tree.body
            if isinstance(node, ast.FunctionDef) and node.name == name]


def test_one_builder_of_a_measurements_estimators():
    for name in ("build_estimator_pair", "build_k_estimator", "EstimatorSpec"):
        where = _definitions(name)
        assert len(where) == 1 and where[0].startswith("ksztri_infer/estimator/build.py"), (name, where)
    # K and its hardened form are built by the builder only (the estimator package aside)
    inside = ("ksztri_infer/estimator/",)
    for name in ("KEstimator", "harden_k"):
        assert not _calls(name, outside=inside), (name, _calls(name, outside=inside))


def test_one_filter_spectrum_and_one_filter_schema():
    assert len(_definitions("filter_pksz")) == 1, _definitions("filter_pksz")
    assert len(_definitions("estimator_filter_schema")) == 1


def test_one_tanh_history_and_one_duration_convention():
    assert len(_definitions("TanhHistory")) == 1, _definitions("TanhHistory")
    where = _assignments("DEFAULT_DZ_CONVENTION")
    assert len(where) == 1 and where[0].startswith("ksztri_infer/theory/durations.py"), where
    from ksztri_infer.theory.durations import DEFAULT_DZ_CONVENTION

    assert DEFAULT_DZ_CONVENTION == "05-95"  # the shipped grids' (Δz_90 = z_05 − z_95)
    # nothing else evaluates ½[1 − tanh((z − z_mid)/w)]: np.tanh appears in the history and
    # the helium term of theory/reionization.py, and in the tSZ SED's x/tanh(x/2)
    tanh = _calls("tanh", outside=("ksztri_infer/theory/reionization.py", "ksztri_infer/seds.py"))
    assert not tanh, tanh


def test_one_json_writer_one_savefig_one_negative_points_plot():
    outside = ("ksztri_infer/outputs.py",)
    # json.dumps only in the writer and in the two hashes (config_hash, the analysis digest)
    dumps = [p for p in _calls("dumps", outside) if not p.startswith(("ksztri_infer/config.py",
                                                                     "ksztri_infer/inference/analysis.py"))]
    assert not dumps, dumps
    assert not _calls("savefig", outside), _calls("savefig", outside)
    assert not _calls("use", outside), _calls("use", outside)  # matplotlib.use("Agg")
    assert not _keyword_uses("mfc", "none", outside), _keyword_uses("mfc", "none", outside)
    for name in ("_clean", "_jsonable", "_json_default", "_atomic_write"):  # the old copies
        assert not _module_functions(name), (name, _module_functions(name))
    assert len(_definitions("atomic_path")) == 1 and len(_definitions("atomic_dir")) == 1


def test_one_population_builder_and_one_poisson_trispectrum():
    where = _definitions("build_populations")
    assert len(where) == 1 and where[0].startswith("ksztri_infer/sky/populations.py"), where
    # populations are made from the sky YAML's D_3000 levels by the builder only
    made = _calls("from_d3000", outside=("ksztri_infer/sky/populations.py",))
    assert not made, made
    for name in ("population_dclkk", "estimator_dclkk", "poisson_dclkk"):
        where = _definitions(name)
        assert len(where) == 1 and where[0].startswith("ksztri_infer/foregrounds/poisson.py"), (name, where)
    # the forecast's Poisson C^KK goes through it
    forecast_calls = [p for p in _calls("estimator_dclkk") if p.startswith("ksztri_infer/forecast/")]
    assert forecast_calls, "the forecast does not use foregrounds.poisson.estimator_dclkk"
