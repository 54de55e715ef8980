"""Config loading and validation."""

import numpy as np
import pytest

from ksztri_infer.config import ConfigError, Field, config_hash, load_yaml, merge, validate

SCHEMA = {
    "seed": Field(int, default=1),
    "noise": {"white": Field(float, default=10.0, check=lambda v: v >= 0, why="must be ≥ 0")},
    "mode": Field(str, default="mv", choices=("mv", "nulled")),
}


def test_defaults_and_types():
    cfg = validate({"noise": {"white": 3}}, SCHEMA)
    assert cfg == {"seed": 1, "noise": {"white": 3.0}, "mode": "mv"}
    assert isinstance(cfg["noise"]["white"], float)


@pytest.mark.parametrize(
    "cfg, match",
    [
        ({"sed": 3}, "unknown config key sed"),
        ({"noise": {"whit": 3}}, "unknown config key noise.whit"),
        ({"noise": {"white": -1}}, "noise.white: must be ≥ 0"),
        ({"seed": 1.5}, "seed must be int"),
        ({"seed": True}, "seed must be int"),
        ({"mode": "x"}, "mode must be one of"),
        ({"noise": 3}, "noise must be a mapping"),
    ],
)
def test_errors_name_the_key(cfg, match):
    with pytest.raises(ConfigError, match=match):
        validate(cfg, SCHEMA)


def test_required_key():
    with pytest.raises(ConfigError, match="missing required config key a"):
        validate({}, {"a": Field(int)})


def test_load_yaml_safe(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("seed: 3\nnoise: {white: 2.5}\n")
    assert validate(load_yaml(p), SCHEMA)["noise"]["white"] == 2.5
    p.write_text("!!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_yaml(p)
    with pytest.raises(ConfigError, match="does not exist"):
        load_yaml(tmp_path / "missing.yaml")


def test_hash_and_merge():
    a = {"x": 1, "y": {"z": 2}}
    assert config_hash(a) == config_hash({"y": {"z": 2}, "x": 1})
    assert config_hash(a) != config_hash({"x": 2, "y": {"z": 2}})
    assert merge(a, {"y": {"w": 3}}) == {"x": 1, "y": {"z": 2, "w": 3}}
    assert a == {"x": 1, "y": {"z": 2}}


def test_config_hash_long_arrays_differing_in_the_middle():
    # numpy abbreviates long arrays when printed: the hash must see every byte
    a = np.zeros(5000)
    b = a.copy()
    b[2500] = 1e-12
    assert config_hash({"cl": a}) != config_hash({"cl": b})
    assert config_hash({"cl": a}) == config_hash({"cl": a.copy()})
    # dtype and shape are part of the key
    assert config_hash({"cl": a}) != config_hash({"cl": a.astype(np.float32)})
    assert config_hash({"cl": a}) != config_hash({"cl": a.reshape(50, 100)})


def test_config_hash_refuses_unhashable_objects():
    with pytest.raises(TypeError, match="cannot hash"):
        config_hash({"x": object()})


def test_unknown_key_suggests_the_nearest_valid_one():
    with pytest.raises(ConfigError, match=r"unknown config key seeed \(did you mean seed\?\)"):
        validate({"seeed": 3}, SCHEMA)
    with pytest.raises(ConfigError) as err:
        validate({"zzz": 3}, SCHEMA)
    assert "did you mean" not in str(err.value)


@pytest.mark.parametrize("text, match", [
    ("noise: {white: .inf}\n", "config key noise.white must be finite, got inf"),
    ("noise: {white: -.inf}\n", "config key noise.white must be finite, got -inf"),
    ("noise: {white: .nan}\n", "config key noise.white must be finite, got nan"),
    ("edges: [100, .inf]\n", "config key edges must hold finite numbers only, got inf"),
    ("extra: {a: [1, {b: .nan}]}\n", "config key extra must hold finite numbers only, got nan"),
])
def test_non_finite_numbers_are_refused(tmp_path, text, match):
    """YAML's .inf/.nan (also inside lists and mappings) never reach a config: a non-finite
    value would be written to JSON outputs as Infinity/NaN (or null) and poison caches."""
    schema = dict(SCHEMA, edges=Field(list, default=[1.0, 2.0]), extra=Field(dict, default={}))
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match.replace("[", r"\[")):
        validate(load_yaml(p), schema)


def test_allow_inf_opts_in_but_never_nan():
    schema = {"cut": Field(float, default=1.0, allow_inf=True)}
    assert validate({"cut": float("inf")}, schema)["cut"] == float("inf")
    assert validate({"cut": -float("inf")}, schema)["cut"] == -float("inf")
    with pytest.raises(ConfigError, match="cut must be finite, got nan"):
        validate({"cut": float("nan")}, schema)


def test_no_schema_default_is_non_finite():
    """Every shipped schema's defaults are finite, so no key needs ``allow_inf``."""
    import importlib
    import math

    def fields(schema):
        for spec in schema.values():
            yield from fields(spec) if isinstance(spec, dict) else (spec,)

    def finite(v):
        if isinstance(v, float):
            return math.isfinite(v)
        if isinstance(v, dict):
            v = list(v.values())
        return all(finite(x) for x in v) if isinstance(v, (list, tuple)) else True

    names = [("sky.schema", "SCHEMA"), ("measure.config", "MEASURE_SCHEMA"),
             ("preprocess.source_pipeline", "SCHEMA"), ("preprocess.ilc_maps", "ILC_SCHEMA"),
             ("theory.template_model", "TEMPLATE_SCHEMA"), ("foregrounds.config", "FOREGROUND_SCHEMA"),
             ("inference.analysis", "ANALYSIS_SCHEMA"), ("forecast.experiment", "EXPERIMENT_SCHEMA")]
    for mod, name in names:
        schema = getattr(importlib.import_module(f"ksztri_infer.{mod}"), name)
        for spec in fields(schema):
            if not spec.required:
                assert finite(spec.default), (mod, name, spec)
            assert not spec.allow_inf, (mod, name, spec)


def test_load_yaml_names_the_file_for_every_failure(tmp_path):
    (tmp_path / "d.yaml").mkdir()
    with pytest.raises(ConfigError, match=r"d.yaml is a folder"):
        load_yaml(tmp_path / "d.yaml")
    (tmp_path / "b.yaml").write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ConfigError, match=r"b.yaml is not a text file"):
        load_yaml(tmp_path / "b.yaml")
    (tmp_path / "l.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"l.yaml must hold a mapping"):
        load_yaml(tmp_path / "l.yaml")
