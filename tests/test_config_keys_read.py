"""Every key of every config schema is read by the code (issue: "keys that nothing reads are
removed"): a schema key is read when some module of the package accesses it as an
attribute of a config object (``cfg.sims.n_rdn0``), or names it in a string (a key passed
on as a mapping, ``getattr``). A key nothing mentions outside its schema fails.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

from ksztri_infer.config import Field

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "ksztri_infer"

SCHEMAS = {
    "ksztri_infer.measure.config": ["MEASURE_SCHEMA"],
    "ksztri_infer.foregrounds.config": ["FOREGROUND_SCHEMA"],
    "ksztri_infer.inference.analysis": ["ANALYSIS_SCHEMA", "_COMPONENT_SCHEMA", "_TEMPLATE_SCHEMA",
                                        "_EXT_SCHEMA"],
    "ksztri_infer.inference.sampler": ["SAMPLER_SCHEMA"],
    "ksztri_infer.forecast.experiment": ["EXPERIMENT_SCHEMA", "_CHANNEL_SCHEMA"],
    "ksztri_infer.theory.template_schema": ["TEMPLATE_SCHEMA"],
    "ksztri_infer.preprocess.source_pipeline": ["SCHEMA"],
    "ksztri_infer.preprocess.ilc_maps": ["ILC_SCHEMA"],
    "ksztri_infer.sky.schema": ["SCHEMA"],
}


def _leaves(schema: dict, prefix=""):
    for key, spec in schema.items():
        if isinstance(spec, dict):
            yield from _leaves(spec, f"{prefix}{key}.")
        elif isinstance(spec, Field):
            yield f"{prefix}{key}", key


@cache
def _mentions() -> tuple:
    """(attribute names read, string constants) over the package, schema modules' own
    schema literals excluded (a key in its schema does not count as read)."""
    attrs, strings = set(), set()
    for path in PKG.rglob("*.py"):
        tree = ast.parse(path.read_text(), str(path))
        skip = set()
        for node in tree.body:  # the schema dict literals themselves
            if isinstance(node, (ast.Assign, ast.AnnAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                if any(isinstance(t, ast.Name) and t.id.endswith("SCHEMA") for t in targets):
                    skip |= {id(n) for n in ast.walk(node)}
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Attribute):
                attrs.add(node.attr)
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                strings.add(node.value)
    return frozenset(attrs), frozenset(strings)


@pytest.mark.parametrize("module", sorted(SCHEMAS))
def test_every_schema_key_is_read(module):
    import importlib

    mod = importlib.import_module(module)
    unread = [f"{name}: {key}" for name in SCHEMAS[module] for key in _unread(getattr(mod, name))]
    assert not unread, f"schema keys nothing reads ({module}): {unread}"


def _unread(schema: dict) -> list:
    attrs, strings = _mentions()
    return [dotted for dotted, key in _leaves(schema) if key not in attrs and key not in strings]


def test_the_scan_would_see_an_unread_key():
    schema = {"sims": {"n_rdn0": Field(int, default=1), "never_read_anywhere": Field(int, default=1)}}
    assert _unread(schema) == ["sims.never_read_anywhere"]
