"""Fisher σ(A) and the Gaussian covariance against the full map-level pipeline.

A smaller run of ``scripts/validate_forecast.py`` (docs/forecast.md, "Validation"): 30
simulated skies through ``run_measurement``. With 30 skies the scatter itself is known to
±13% (1/sqrt(2·29)), so the test allows the 20% of the issue plus two standard errors; the
script with 200 skies gives the quoted numbers.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "validate_forecast.py"


def _load():
    spec = importlib.util.spec_from_file_location("validate_forecast", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_fisher_sigma_matches_map_level_scatter(tmp_path):
    v = _load()
    n = 30
    res = v.summarise(v.run(n, seed0=2000, workdir=tmp_path))
    err = 1 / np.sqrt(2 * (n - 1))
    assert abs(res["ratio_scatter_to_fisher"] - 1) < 0.2 + 2 * err, res
    r = np.array(res["ratio_sky_to_gaussian"])
    assert np.all(np.abs(r - 1) < 0.2 + 2 * err), res
