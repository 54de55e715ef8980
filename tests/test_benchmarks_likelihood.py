"""The likelihood timing behind `ksztri bench`."""

from __future__ import annotations

import numpy as np
import pytest
from ksztri_infer.benchmarks.likelihood import bench_likelihood, time_likelihood_call


def test_bench_likelihood_is_the_stated_problem():
    lik = bench_likelihood()
    assert lik.meas.n_bins == 8 and lik.free == ["A_kSZ", "A_late", "z_mid", "dz"]
    assert lik.components[0].kind == "grid"
    x = np.array([2.0, 1.0, 8.0, 2.5])
    m = 2.0 * lik.components[0].grid.eval(8.0, 2.5) + lik.components[1].t0
    r = lik.data - m
    h = (400 - 8 - 2) / 399
    assert lik.loglike(x) == pytest.approx(-0.5 * h * r @ np.linalg.inv(lik.meas.cov) @ r, rel=1e-10)
    t = time_likelihood_call(n_calls=500)
    assert 0 < t < 1e-2  # microseconds in practice; the bound only catches a broken path


def test_bench_cli_reports_likelihood_time(capsys):
    import json

    from ksztri_infer.cli import main

    assert main(["bench", "--grid", "128", "--res", "4.0", "--lmin", "800", "--lmax", "1500",
                 "--repeats", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["likelihood_call_seconds"] > 0
