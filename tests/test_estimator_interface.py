"""One estimator interface: keyword-only spectra, hardened × plain N0, fingerprints."""

import numpy as np
import pytest
from spectra_helpers import cmb_like, flat_dl, white

from ksztri_infer.estimator import Estimator, KEstimator, harden_k
from ksztri_infer.flatsky import FlatSkyGeometry, fourier_mask

LMIN, LMAX = 1000, 2500


@pytest.fixture(scope="module")
def setup():
    g = FlatSkyGeometry((128, 128), 1.5)
    cs = cmb_like()
    ct = cs + white(20.0)
    k = KEstimator(g, flat_dl(3.0), ct, LMIN, LMAX, Lmax=800)
    hk = harden_k(k, ["lensing"], cl_grad=cs)
    return g, cs, ct, k, hk


def test_every_estimator_implements_the_protocol(setup):
    _, _, _, k, hk = setup
    assert isinstance(k, Estimator)
    assert isinstance(hk, Estimator)
    assert isinstance(hk.contaminants[0], Estimator)


def test_spectra_are_keyword_only(setup):
    # an estimator and a spectrum passed by position must not be confused
    _, cs, ct, k, hk = setup
    with pytest.raises(TypeError):
        k.n0_work(k, ct)
    with pytest.raises(TypeError):
        hk.n0_work(ct)  # would have silently been cl_ac before
    with pytest.raises(TypeError):
        hk.n0(None, ct)


def test_hardened_cross_n0_with_plain_and_itself(setup):
    _, cs, ct, k, hk = setup
    # hardened × itself is the default
    np.testing.assert_allclose(hk.n0_work(hk), hk.n0_work(), rtol=1e-12)
    # hardened × plain: Σ_i c_i N0(x_i, K); symmetric in the two orders
    direct = sum(c * e.n0_work(k) for c, e in zip(hk._coeffs, hk.estimators))
    np.testing.assert_allclose(hk.n0_work(k), direct, rtol=1e-12, atol=0)
    np.testing.assert_allclose(k.n0_work(hk), hk.n0_work(k), rtol=1e-10, atol=1e-30)
    # the hardened estimate is uncorrelated with the lensing estimate (optimal estimators)
    phi = hk.contaminants[0]
    sel = (k.work.lmap > 50) & (k.work.lmap < 700)
    cov = hk.n0_work(phi)[sel]
    scale = np.sqrt(hk.n0_work()[sel] * phi.n0_work()[sel])
    assert np.max(np.abs(cov) / scale) < 1e-6
    # while K itself is correlated with it
    assert np.max(np.abs(k.n0_work(phi)[sel]) / np.sqrt(k.n0_work()[sel] * phi.n0_work()[sel])) > 1e-2


def test_fingerprints_identify_the_estimate(setup):
    g, cs, ct, k, hk = setup
    same = KEstimator(g, flat_dl(3.0), ct.copy(), LMIN, LMAX, Lmax=800)
    assert same.fingerprint() == k.fingerprint()
    changed = {
        "filter": KEstimator(g, flat_dl(3.0), ct * (1 + 1e-9 * (np.arange(ct.size) == 2000)), LMIN, LMAX,
                             Lmax=800),
        "pksz": KEstimator(g, flat_dl(3.5), ct, LMIN, LMAX, Lmax=800),
        "lmin": KEstimator(g, flat_dl(3.0), ct, LMIN + 10, LMAX, Lmax=800),
        "Lmax": KEstimator(g, flat_dl(3.0), ct, LMIN, LMAX, Lmax=700),
        "mask": KEstimator(g, flat_dl(3.0), ct, LMIN, LMAX, Lmax=800, fourier_mask=fourier_mask(g, 90, 50)),
        "grid": KEstimator(FlatSkyGeometry((128, 128), 1.4), flat_dl(3.0), ct, LMIN, LMAX, Lmax=800),
        "legB": KEstimator(g, flat_dl(3.0), ct, LMIN, LMAX, Lmax=800, cl_tot_b=ct * 1.01),
    }
    prints = {name: e.fingerprint() for name, e in changed.items()}
    prints["hardened"] = hk.fingerprint()
    prints["both"] = harden_k(k, ["lensing", "sources"], cl_grad=cs).fingerprint()
    prints["base"] = k.fingerprint()
    assert len(set(prints.values())) == len(prints), prints


def test_compact_combine_equals_the_full_estimate_at_low_L(setup):
    """combine(..., modes) (pruned transforms) gives the full estimate's modes |L| ≤ L_cut,
    for K (one product) and lensing-hardened K (gradient products with L monomials)."""
    from ksztri_infer.flatsky import gaussian_harm
    from ksztri_infer.flatsky.compact import CompactModes

    g, cs, ct, k, hk = setup
    rng = np.random.default_rng(3)
    ta, tb = gaussian_harm(g, ct, rng), gaussian_harm(g, ct, rng)
    modes = CompactModes(k.work, 400.0)
    for est in (k, hk):
        ma, mb = est.filter_leg(ta, "a"), est.filter_leg(tb, "b")
        full = est.combine(ma, mb)
        got = est.combine(ma, mb, modes)
        np.testing.assert_allclose(got, full[k.work.lmap <= 400.0], rtol=1e-10,
                                   atol=1e-10 * np.abs(full).max())
        assert np.abs(got).max() > 0
