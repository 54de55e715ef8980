"""The cobaya adapter wraps the same log-likelihood (skipped without the [cobaya] extra)."""

from __future__ import annotations

import numpy as np
import pytest
from inference_helpers import L8, corr_cov, write_measurement, write_table, write_yaml

cobaya = pytest.importorskip("cobaya", reason="cobaya not installed (pip install 'ksztri_infer[cobaya]')")


def test_cobaya_model_matches_package_likelihood(tmp_path):
    from cobaya.model import get_model

    from ksztri_infer.inference.analysis import load_analysis
    from ksztri_infer.inference.cobaya_adapter import cobaya_info

    shape = 1e-3 * (L8 / 100) ** -0.5
    fg = 3e-3 * (L8 / 100) ** -1.0
    C = corr_cov(0.2 * (shape + fg))
    d = shape + 0.5 * fg + np.random.default_rng(1).multivariate_normal(np.zeros(8), C)
    write_measurement(tmp_path / "m.json", L8, d, C, n_sims=300)
    write_table(tmp_path / "k.txt", L8, shape)
    write_table(tmp_path / "f.txt", L8, fg)
    lf = write_yaml(tmp_path / "l.yaml", {
        "measurement": "m.json",
        "components": [{"name": "ksz", "template": {"table": "k.txt", "scaling": {"power_law": {
            "pivot": {"z_mid": 8.0, "dz": 4.0}, "index": {"z_mid": 2.519, "dz": 1.737}}}}},
            {"name": "fg", "template": {"table": "f.txt"}, "amplitude": "A_fg"}],
        "params": {"A_fg": {"uniform": [0, 3]}, "z_mid": {"gauss": [7.69, 0.75]},
                   "dz": {"loguniform": [0.1, 40]}},
        "constraints": [{"linear": {"z_mid": 1.0, "dz": -0.2}, "min": 5.5}]})
    lik = load_analysis(lf).likelihood
    model = get_model(cobaya_info(lf))
    pts = [dict(A_fg=0.4, z_mid=7.5, dz=3.0), dict(A_fg=1.2, z_mid=8.2, dz=6.0)]
    ll = [model.loglikes(p)[0][0] for p in pts]
    ours = [lik.loglike(np.array([p["A_fg"], p["z_mid"], p["dz"]])) for p in pts]
    np.testing.assert_allclose(ll, ours, rtol=1e-12)
    # the posterior (cobaya's translated priors) differs from ours by a constant only
    lp = [model.logposterior(p).logpost for p in pts]
    mine = [lik.logpost(np.array([p["A_fg"], p["z_mid"], p["dz"]])) for p in pts]
    assert lp[1] - lp[0] == pytest.approx(mine[1] - mine[0], rel=1e-9)
    # the file's linear constraint holds inside cobaya too
    assert model.loglikes(dict(A_fg=0.4, z_mid=6.0, dz=5.0))[0][0] == -np.inf
