"""The shipped analysis definitions (likelihoods/act_dr6_like_*.yaml and their measure
configs) validate and run on a measurement in ksztri measure's default bins."""

import json
from pathlib import Path

import numpy as np
import pytest
from ksztri_infer.likelihoods import __file__ as LIK_INIT

from ksztri_infer.cli import main
from ksztri_infer.config import as_dict, load_yaml
from ksztri_infer.measure.config import validate_measure_config
from ksztri_infer.theory.templates import TemplateGrid

LIK = Path(LIK_INIT).parent
NAMES = ["baseline", "lmax5000", "one_leg_nulled", "lensing_hardened"]


@pytest.mark.parametrize("name", NAMES)
def test_measure_configs_validate(name):
    cfg = validate_measure_config(load_yaml(LIK / f"measure_act_dr6_like_{name}.yaml"))
    assert cfg.lmin == 3000 and len(cfg.L_edges) == 9
    expect = {"lmax5000": ("lmax", 5000), "one_leg_nulled": ("legs", ["mv", "tsz_cib_nulled", "mv", "mv"]),
              "lensing_hardened": ("hardening", "lensing")}.get(name)
    if expect:
        assert as_dict(cfg)[expect[0]] == expect[1]


@pytest.mark.parametrize("name", ["baseline", "lmax5000"])
def test_analysis_samples_a_measurement_in_the_default_bins(name, tmp_path):
    cfg = validate_measure_config(load_yaml(LIK / f"measure_act_dr6_like_{name}.yaml"))
    lik = load_yaml(LIK / f"act_dr6_like_{name}.yaml")
    grid = TemplateGrid.from_npz(LIK / lik["components"][0]["template"]["grid"])
    t = np.asarray(grid.eval(10.0, 2.8), float)
    rng = np.random.default_rng(1)
    sig = 30 * t
    meas = {"L_edges": list(cfg.L_edges), "clkk": list(100 * t + sig * rng.standard_normal(t.size)),
            "cov": np.diag(sig**2).tolist(), "n_sims": 128, "convention": "unit"}
    (tmp_path / "m.json").write_text(json.dumps(meas))
    out = tmp_path / "chains"
    assert main(["sample", "--likelihood", f"act_dr6_like_{name}", "--measurement", str(tmp_path / "m.json"),
                 "--out", str(out), "--max-steps", "400", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert abs(s["params"]["A_kSZ"]["mean"] - 100) < 5 * 30 / np.sqrt(t.size)
