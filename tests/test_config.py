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
