"""Forecast noise of C^KK: the pairing terms reproduce the analytic N0, and the cross-split
variance formula matches a Monte Carlo of SplitKSet / cross_split_power on Gaussian splits."""

import numpy as np
import pytest

from ksztri_infer.estimator import KEstimator
from ksztri_infer.estimator.splits import SplitKSet, cross_split_spectrum
from ksztri_infer.flatsky import Binner, FlatSkyGeometry, gaussian_harm
from ksztri_infer.forecast.noise import cross_split_variance, kk_noise, pairing_terms

LMAX = 6000


def _spectra():
    ell = np.arange(LMAX + 1, dtype=float)
    s = np.zeros(LMAX + 1)
    s[1:] = 2 * np.pi * (3000 * np.exp(-((ell[1:] / 1400) ** 1.3)) + 40) / (ell[1:] * (ell[1:] + 1))
    n_split = np.full(LMAX + 1, (30 * np.pi / 10800) ** 2)  # 30 μK·arcmin per split
    n_split[0] = 0
    return s, n_split


def _est(geom, m, s, n_split):
    ell = np.arange(LMAX + 1, dtype=float)
    cl_pksz = np.where(ell > 0, 2 * np.pi / np.maximum(ell * (ell + 1), 1), 0.0)
    tot = s + n_split / m
    tot[0] = tot[1]
    return KEstimator(geom, cl_pksz, tot, 1500, 3000, Lmax=600)


def test_pairing_terms_reproduce_the_analytic_n0():
    geom = FlatSkyGeometry((128, 128), 2.0)
    s, n = _spectra()
    m = 4
    est = _est(geom, m, s, n)
    edges = np.array([100.0, 250.0, 400.0, 550.0])
    binner = Binner(geom, edges)
    P = pairing_terms(est, s, n, edges, bin_fn=binner.bin)
    n0_auto = 2 * (P["SS"] + 2 * P["SN"] / m + P["NN"] / m**2)
    np.testing.assert_allclose(n0_auto, binner.bin(est.n0()), rtol=1e-10)
    np.testing.assert_allclose(n0_auto, binner.bin(2 * est.norm), rtol=1e-6)
    # noise-free limit: the cross-split variance is that of the noise-free auto spectrum
    z = {k: (v if k == "SS" else 0 * v) for k, v in P.items()}
    c = np.full(3, 1e-3)
    np.testing.assert_allclose(cross_split_variance(z, c, m), (c + 2 * P["SS"]) ** 2, rtol=1e-12)
    # many splits: the cross-split penalty vanishes (→ the coadd's auto variance)
    v_many = cross_split_variance(P, c, 40)
    n0_40 = 2 * (P["SS"] + 2 * P["SN"] / 40 + P["NN"] / 1600)
    np.testing.assert_allclose(v_many, (c + n0_40) ** 2, rtol=0.02)


def test_more_splits_reduce_the_cross_split_penalty():
    geom = FlatSkyGeometry((96, 96), 2.0)
    s, n_coadd = _spectra()
    edges = np.array([100.0, 300.0, 500.0])
    effs = []
    for m in (4, 5, 6, 8, 12):
        est = _est(geom, m, s, n_coadd * m)  # fixed coadd depth, m splits
        binner = Binner(geom, edges)
        v, n0eff, _ = kk_noise(est, s, n_coadd * m, m, edges, np.zeros(2), "cross_split",
                               bin_fn=binner.bin)
        _, n0auto, _ = kk_noise(est, s, n_coadd * m, m, edges, np.zeros(2), "auto",
                                bin_fn=binner.bin)
        assert np.all(n0eff > n0auto)
        effs.append(n0eff / n0auto)
    effs = np.array(effs)
    assert np.all(np.diff(effs, axis=0) < 0), effs


@pytest.mark.slow
def test_cross_split_variance_matches_monte_carlo():
    """Var of the binned C^× over Gaussian split skies = 2 tr(QΣQΣ) / N_modes (and the auto
    spectrum's 2 (N0)² / N_modes) within the Monte-Carlo error."""
    geom = FlatSkyGeometry((128, 128), 2.0)
    s, n = _spectra()
    m = 4
    est = _est(geom, m, s, n)
    edges = np.array([100.0, 250.0, 400.0, 550.0])
    b_in = Binner(geom, edges)
    b_work = Binner(est.work, edges)
    P = pairing_terms(est, s, n, edges, bin_fn=b_in.bin)
    v_x, _, _ = kk_noise(est, s, n, m, edges, np.zeros(3), "cross_split", bin_fn=b_in.bin)
    v_a, _, _ = kk_noise(est, s, n, m, edges, np.zeros(3), "auto", bin_fn=b_in.bin)
    pred_x = 2 * v_x / b_in.counts
    pred_a = 2 * v_a / b_in.counts
    rng = np.random.default_rng(5)
    cx, ca = [], []
    for _ in range(160):
        sky = gaussian_harm(geom, s, rng)
        splits = [sky + gaussian_harm(geom, n, rng) for _ in range(m)]
        ks = SplitKSet.from_splits(est, splits)
        cx.append(cross_split_spectrum(ks, binner=b_work))
        k = est.reconstruct(sum(splits) / m)
        ca.append(b_in.spectrum(k))
    var_x, var_a = np.var(cx, axis=0, ddof=1), np.var(ca, axis=0, ddof=1)
    err = np.sqrt(2 / 159)  # relative error of a sample variance (Gaussian)
    assert np.all(np.abs(var_x / pred_x - 1) < 3.5 * err + 0.05), (var_x / pred_x)
    assert np.all(np.abs(var_a / pred_a - 1) < 3.5 * err + 0.05), (var_a / pred_a)
    assert np.all(pred_x > pred_a)  # the cross-split estimator pays for its noise-free mean
    assert P["NN"].min() > 0
