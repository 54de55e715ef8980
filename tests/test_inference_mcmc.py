"""MCMC posteriors against analytic answers and brute-force grid evaluations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from inference_helpers import (
    EDGES8,
    L8,
    corr_cov,
    grid_model,
    hpd_limits,
    quantile,
    synthetic_grid,
    write_measurement,
    write_table,
    write_yaml,
)

from ksztri_infer.inference.analysis import load_analysis
from ksztri_infer.inference.fit import gls_joint
from ksztri_infer.inference.report import build_summary
from ksztri_infer.inference.sampler import chain_samples, run_emcee


def _run(lik_path, out, **kw):
    a = load_analysis(lik_path)
    settings = replace(a.sampler, pool=1, progress=False, **kw)
    r = run_emcee(a.likelihood, out, settings, fingerprint=a.fingerprint)
    x, lp, dis, th = chain_samples(r.path, r.autocorr_time)
    summary, _, _ = build_summary(a, r, x, lp, dis, th)
    return a, r, summary


@pytest.mark.slow
def test_linear_gaussian_matches_gls(tmp_path):
    """Two free amplitudes, flat wide priors: posterior = the GLS Gaussian (mean, σ, 95%)."""
    t1, t2 = (L8 / 100) ** -0.5, (L8 / 100) ** -1.5
    C = corr_cov(0.1 * t1 + 0.1 * t2)
    d = t1 + 2.0 * t2 + np.random.default_rng(3).multivariate_normal(np.zeros(8), C)
    write_measurement(tmp_path / "m.json", L8, d, C)
    write_table(tmp_path / "t1.txt", L8, t1)
    write_table(tmp_path / "t2.txt", L8, t2)
    write_yaml(tmp_path / "l.yaml", {
        "measurement": "m.json", "covariance": {"correction": "none"},
        "components": [{"name": "a", "template": {"table": "t1.txt"}, "amplitude": "A1"},
                       {"name": "b", "template": {"table": "t2.txt"}, "amplitude": "A2"}],
        "params": {"A1": {"uniform": [-20, 20]}, "A2": {"uniform": [-20, 20]}},
        "sampler": {"walkers": 32, "max_steps": 6000, "seed": 2, "tau_factor": 200}})
    _, r, s = _run(tmp_path / "l.yaml", tmp_path / "out")
    # analytic route: weighted least squares with numpy's lstsq on whitened data
    W = np.linalg.inv(np.linalg.cholesky(C))
    A, *_ = np.linalg.lstsq(W @ np.array([t1, t2]).T, W @ d, rcond=None)
    cov = np.linalg.inv((W @ np.array([t1, t2]).T).T @ (W @ np.array([t1, t2]).T))
    Ag, covg = gls_joint(np.array([t1, t2]), d, np.linalg.inv(C))
    np.testing.assert_allclose(Ag, A, rtol=1e-10)
    np.testing.assert_allclose(covg, cov, rtol=1e-10)
    for i, n in enumerate(("A1", "A2")):
        p, sig = s["params"][n], np.sqrt(cov[i, i])
        assert p["mean"] == pytest.approx(A[i], rel=0.02)
        assert p["std"] == pytest.approx(sig, rel=0.02)
        np.testing.assert_allclose(p["limits_95"], A[i] + np.array([-1, 1]) * 1.959964 * sig, rtol=0.02)
        assert p["upper_95"] == pytest.approx(A[i] + 1.644854 * sig, rel=0.02)
    assert s["amplitude_fit"]["joint"]["a"]["value"] == pytest.approx(A[0], rel=1e-9)


@pytest.mark.slow
def test_bounded_amplitude_upper_limit_matches_dense_grid(tmp_path):
    """A ≥ 0 with data near zero: one-sided 95% upper limit = the 95% point of the 1D posterior."""
    t = (L8 / 100) ** -0.8
    C = corr_cov(0.5 * t, rho=0.2)
    d = 0.1 * t + np.random.default_rng(5).multivariate_normal(np.zeros(8), C)  # Â ≈ 0.8 σ
    write_measurement(tmp_path / "m.json", L8, d, C, n_sims=300)
    write_table(tmp_path / "t.txt", L8, t)
    write_yaml(tmp_path / "l.yaml", {
        "measurement": "m.json", "covariance": {"correction": "hartlap"},
        "components": [{"name": "ksz", "template": {"table": "t.txt"}, "amplitude": "A_kSZ"}],
        "params": {"A_kSZ": {"uniform": [0.0, 5.0]}},
        "sampler": {"walkers": 32, "max_steps": 8000, "seed": 4, "tau_factor": 300}})
    a, r, s = _run(tmp_path / "l.yaml", tmp_path / "out")
    # dense grid from the analytic Gaussian in A (χ² by hand, Hartlap factor by hand)
    h = (300 - 8 - 2) / (300 - 1)
    Ci = np.linalg.inv(C) * h
    A = np.linspace(0.0, 5.0, 200001)
    chi2 = (d @ Ci @ d) - 2 * A * (t @ Ci @ d) + A ** 2 * (t @ Ci @ t)
    p = np.exp(-0.5 * (chi2 - chi2.min()))
    up = quantile(A, p, 0.95)
    assert s["params"]["A_kSZ"]["upper_95"] == pytest.approx(up, rel=0.02)
    assert s["params"]["A_kSZ"]["limits_95_type"] == "one tail upper limit"  # getdist, prior edge
    m = float(np.sum(A * p) / p.sum())
    assert s["params"]["A_kSZ"]["mean"] == pytest.approx(m, rel=0.02)


def _grid_marginals(lik, zs, ds):
    lp = np.array([[lik.logpost(np.array([z, d])) for d in ds] for z in zs])
    p = np.exp(lp - lp.max())
    return p.sum(axis=1), p.sum(axis=0)


@pytest.mark.slow
def test_zmid_dz_posterior_from_grid_matches_brute_force(tmp_path):
    """(z_mid, Δz) from a theory grid file: getdist 95% limits vs the same posterior on a 2D grid."""
    gpath, _ = synthetic_grid(tmp_path / "grid.npz")
    truth = grid_model(8.5, 2.5)
    C = corr_cov(0.12 * truth, rho=0.2)
    d = truth + np.random.default_rng(11).multivariate_normal(np.zeros(8), C)
    write_measurement(tmp_path / "m.json", L8, d, C, L_edges=EDGES8)
    write_yaml(tmp_path / "l.yaml", {
        "measurement": "m.json", "covariance": {"correction": "none"},
        "components": [{"name": "ksz", "template": {"grid": "grid.npz"}}],
        "params": {"z_mid": {"uniform": [6.0, 11.0]}, "dz": {"uniform": [0.6, 7.0]}},
        "sampler": {"walkers": 24, "max_steps": 5000, "seed": 3, "tau_factor": 200}})
    a, r, s = _run(tmp_path / "l.yaml", tmp_path / "out")
    zs, ds = np.linspace(6.0, 11.0, 201), np.linspace(0.6, 7.0, 201)
    pz, pd = _grid_marginals(a.likelihood, zs, ds)
    for name, x, p in (("z_mid", zs, pz), ("dz", ds, pd)):
        lo, hi = hpd_limits(x, p)
        np.testing.assert_allclose(s["params"][name]["limits_95"], [lo, hi], rtol=0.03)
        assert s["params"][name]["mean"] == pytest.approx(np.sum(x * p) / p.sum(), rel=0.02)
    # built-in derived parameters of the history are reported; a grid file that records no
    # dz_convention is a file written before grids did: read as LEGACY_DZ_CONVENTION (10-90)
    assert {"tau", "dz_tanh_25_75", "z_end"} <= set(s["params"])
    assert s["dz_convention"] == "10-90"


@pytest.mark.slow
def test_power_law_table_with_constraint_matches_brute_force(tmp_path):
    """Power-law-scaled table, Gaussian z_mid prior and z_mid − Δz_50/2 ≥ 5.5 (via a derived
    linear parameter): 95% limits vs a brute-force 2D grid of the same posterior."""
    shape = 1e-3 * (L8 / 100) ** -0.5
    truth = shape * (7.0 / 8) ** 2.519 * (2.0 / 4) ** 1.737
    C = corr_cov(0.15 * truth, rho=0.2)
    d = truth + np.random.default_rng(2).multivariate_normal(np.zeros(8), C)
    write_measurement(tmp_path / "m.json", L8, d, C, n_sims=500)
    write_table(tmp_path / "t.txt", L8, shape)
    write_yaml(tmp_path / "l.yaml", {
        "measurement": "m.json", "covariance": {"correction": "hartlap"},
        "components": [{"name": "ksz", "template": {"table": "t.txt", "scaling": {"power_law": {
            "pivot": {"z_mid": 8.0, "dz": 4.0}, "index": {"z_mid": 2.519, "dz": 1.737}}}}}],
        "params": {"z_mid": {"gauss": [7.0, 0.75]}, "dz": {"uniform": [0.1, 10.0]}},
        "derived": {"dz_50": {"linear": {"dz": 0.387}, "offset": 0.009}},
        "constraints": [{"linear": {"z_mid": 1.0, "dz_50": -0.5}, "min": 5.5}],
        "sampler": {"walkers": 24, "max_steps": 8000, "seed": 5, "tau_factor": 200}})
    a, r, s = _run(tmp_path / "l.yaml", tmp_path / "out")
    zs, ds = np.linspace(7.0 - 6 * 0.75, 7.0 + 6 * 0.75, 301), np.linspace(0.1, 10.0, 301)
    lik = a.likelihood
    # independent route: χ² by hand with the analytic power law
    h = (500 - 8 - 2) / (500 - 1)
    Ci = np.linalg.inv(C) * h
    Z, D = np.meshgrid(zs, ds, indexing="ij")
    amp = (Z / 8) ** 2.519 * (D / 4) ** 1.737
    r_ = d[None, None, :] - amp[..., None] * shape
    chi2 = np.einsum("ijk,kl,ijl->ij", r_, Ci, r_)
    lp = -0.5 * chi2 - 0.5 * ((Z - 7.0) / 0.75) ** 2
    lp[Z - 0.5 * (0.387 * D + 0.009) < 5.5] = -np.inf
    # the package's likelihood agrees with the hand computation point by point
    for i, j in ((50, 40), (200, 10), (300, 300)):
        v = lik.logpost(np.array([zs[i], ds[j]]))
        assert (v == -np.inf and lp[i, j] == -np.inf) or v - lp[i, j] == pytest.approx(
            lik.logpost(np.array([zs[200], ds[40]])) - lp[200, 40], abs=1e-8)
    p = np.exp(lp - lp.max())
    pz, pd = p.sum(axis=1), p.sum(axis=0)
    for name, x, pm in (("z_mid", zs, pz), ("dz", ds, pd)):
        lo, hi = hpd_limits(x, pm)
        np.testing.assert_allclose(s["params"][name]["limits_95"], [lo, hi], rtol=0.03)
    dz50 = s["params"]["dz_50"]
    assert dz50["mean"] == pytest.approx(0.387 * s["params"]["dz"]["mean"] + 0.009, rel=1e-6)
    assert dz50["limits_95"][0] >= 0.387 * 0.1 + 0.009 - 1e-12  # range carried to the derived one
    assert s["constraints"] == ["5.5 ≤ z_mid − 0.5 dz_50"]
