"""Fisher σ(A) and the Gaussian covariance against the full map-level pipeline.

A smaller run of ``scripts/validate_forecast.py`` (docs/forecast.md, "Validation"): 30
simulated skies through ``run_measurement``. With 30 skies the scatter itself is known to
±13% (1/sqrt(2·29)), so the test allows the 20% of the issue plus two standard errors; the
script with 200 skies gives the quoted numbers.
"""

import numpy as np
import pytest
from forecast_helpers import measure_skies, prediction

from ksztri_infer.forecast.validation import measurement_config, summarise


@pytest.mark.slow
def test_fisher_sigma_matches_map_level_scatter(tmp_path):
    n = 30
    cfg = measurement_config()
    res = summarise(measure_skies(n, cfg, seed0=2000, workdir=tmp_path), prediction(),
                    cfg["sims"]["n_cov"])
    err = 1 / np.sqrt(2 * (n - 1))
    assert abs(res["ratio_scatter_to_fisher"] - 1) < 0.2 + 2 * err, res
    r = np.array(res["ratio_sky_to_gaussian"])
    assert np.all(np.abs(r - 1) < 0.2 + 2 * err), res
