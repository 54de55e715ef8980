"""The package's estimators on the curved-sky backend (``docs/sphere.md``, "Estimators").

Independent routes: the backend-free full-sky normalisations of ``sphere.normalisation``
(themselves checked against brute-force Wigner-3j sums and pytempura), Monte Carlo over
Gaussian full-sky simulations (N0), an injected modulation recovered with unit response,
and the brute-force cross-split sum.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from spectra_helpers import cmb_like, flat_dl, white

from ksztri_infer.estimator import KEstimator, LensingEstimator, SplitKSet, cross_split_power, harden_k
from ksztri_infer.seeding import stream

sphere = pytest.importorskip("ksztri_infer.sphere.geometry")
from ksztri_infer.sphere import k_normalisation, lensing_normalisation  # noqa: E402

CarGeometry = sphere.CarGeometry
LMIN, LMAX, LOUT = 150.0, 300.0, 60


@pytest.fixture(scope="module")
def full():
    """Full sky at 30′ (360 rows), alms to ℓ = 300; the estimators work on their own grid."""
    return CarGeometry.from_footprint(30.0, lmax=int(LMAX))


def _spectra():
    pk, ct = flat_dl(3.0), cmb_like() + white(8.0)
    return pk, ct


def _m0(g, h):
    """The m = 0 alms (ℓ = 0 … lmax): an isotropic harmonic array's ℓ profile."""
    return np.asarray(h)[: g.lmax + 1].real


def test_k_norm_is_the_full_sky_normalisation(full):
    pk, ct = _spectra()
    k = KEstimator(full, pk, ct, LMIN, LMAX, cl_tot_b=1.5 * ct, Lmax=LOUT)
    ref = k_normalisation(pk, ct, 1.5 * ct, LMIN, LMAX, LOUT)
    got = _m0(full, k.norm)[: LOUT + 1]
    np.testing.assert_allclose(got[1:], ref[1:], rtol=1e-9)
    assert np.all(full.lmap[k.norm != 0] <= LOUT)


def test_lensing_norm_in_casimir_form_is_the_full_sky_normalisation(full):
    _, ct = _spectra()
    cg = cmb_like()
    phi = LensingEstimator(full, cg, ct, LMIN, LMAX, Lmax=LOUT)
    assert phi.form == "casimir"
    ref = lensing_normalisation(cg, ct, None, LMIN, LMAX, LOUT)
    got = _m0(full, phi.norm)[: LOUT + 1]
    np.testing.assert_allclose(got[2:], ref[2:], rtol=1e-6)


def test_mc_n0_and_hardened_n0_on_the_full_sky(full):
    """⟨|K_LM|²⟩ over Gaussian full-sky draws = the analytic N0 (= 2N for identical legs)."""
    pk, ct = _spectra()
    k = KEstimator(full, pk, ct, LMIN, LMAX, Lmax=LOUT)
    h = harden_k(k, ("lensing",), cl_grad=cmb_like())
    b = full.binner([5, 20, 40, 60])
    rng = stream(0, "test", "sphere-n0")
    raw, bh = [], []
    for _ in range(6):
        t = full.gaussian_harm(ct, rng)
        raw.append(b.spectrum(k.reconstruct(t)))
        bh.append(b.spectrum(h.reconstruct(t)))
    for samples, est in ((raw, k), (bh, h)):
        s = np.asarray(samples)
        mean, err = s.mean(0), s.std(0, ddof=1) / np.sqrt(len(s))
        expect = b.bin(est.n0())
        assert np.all(np.abs(mean - expect) < 4 * err + 0.01 * expect), (mean / expect)
    np.testing.assert_allclose(b.bin(k.n0()), 2 * b.bin(k.norm), rtol=1e-10)


def _brute_cross(xs, ys, m):
    tot = 0.0
    for i, j, kk, ll in itertools.permutations(range(m), 4):
        tot = tot + (xs[(i, j)] * np.conj(ys[(kk, ll)])).real
    return tot


def test_cross_split_set_equals_brute_force():
    g = CarGeometry.from_footprint(30.0, lmax=250)
    m, rng = 4, stream(1, "test", "sphere-splits")
    pk, ct = flat_dl(3.0), cmb_like() + white(20.0)
    k = KEstimator(g, pk, ct, 100, 250, Lmax=60)
    splits = [g.gaussian_harm(ct, rng) for _ in range(m)]
    sym = SplitKSet.from_splits(k, splits)
    pairs = {(i, j): sym.pair(i, j) for i in range(m) for j in range(m) if i != j}
    brute = _brute_cross(pairs, pairs, m) / (k.work.area * m * (m - 1) * (m - 2) * (m - 3))
    np.testing.assert_allclose(cross_split_power(sym), brute, rtol=1e-10,
                               atol=1e-12 * np.abs(brute).max())
    np.testing.assert_allclose(k.legs.to_input(sym.pair(0, 1)), k.reconstruct(splits[0], splits[1]),
                               rtol=1e-12, atol=1e-30)


def _tau_spectrum(amp=2e-5, lcut=40.0, lmax=3000):
    """Large-scale modulation; rms τ ≈ 0.07 on the full sky (1 + τ > 0 everywhere)."""
    ell = np.arange(lmax + 1.0)
    cl = amp * np.exp(-((ell / lcut) ** 2))
    cl[0] = 0.0
    return cl


@pytest.mark.slow
def test_full_sky_injected_modulation_recovered_with_unit_response():
    """T = g sqrt(1 + τ) on the full sky: ⟨K̂ τ*⟩/⟨τ τ*⟩ = 1 within 3% (issue 21).

    K̂ of the same sky unmodulated is subtracted: its mean field and most of its Gaussian
    noise cancel, so two skies measure the response to well under 1%."""
    lmin, lmax, lout = 1000.0, 1500.0, 100
    g = CarGeometry.from_footprint(6.75, lmax=int(lmax))  # Nyquist 1600
    pk = flat_dl(30.0)
    ctau = _tau_spectrum()
    k = KEstimator(g, pk, pk + white(3.0), lmin, lmax, Lmax=lout)
    b = g.binner([4, 20, 50, 100])
    rng = stream(2, "test", "sphere-modulation")
    cross, auto = [], []
    for _ in range(2):
        t_map = g.harm2map(g.gaussian_harm(pk, rng))
        tau_h = g.gaussian_harm(ctau, rng)
        tau = g.harm2map(tau_h)
        assert tau.min() > -1
        noise = g.gaussian_harm(white(3.0), rng)
        t = g.map2harm(t_map * np.sqrt(1 + tau)) + noise
        kh = k.reconstruct(t) - k.reconstruct(g.map2harm(t_map) + noise)
        cross.append(b.spectrum(kh, tau_h))
        auto.append(b.spectrum(tau_h))
    ratio = np.sum(cross, axis=0) / np.sum(auto, axis=0)
    np.testing.assert_allclose(ratio, 1.0, atol=0.03)


def test_filter_and_r24_conventions_on_the_sphere(full):
    """c_L of the ``filter`` convention is 1/(N_L F_L), F_L = Σ (3j)² W^A W^B (the full-sky
    sum, by the backend-free quadrature); ``r24_spt`` divides by ∫ ℓ dℓ/2π W² (a number)."""
    from ksztri_infer.sphere import kernel_integral_1d

    pk, ct = _spectra()
    k = KEstimator(full, pk, ct, LMIN, LMAX, Lmax=LOUT)
    ell = np.arange(int(LMAX) + 1.0)
    w = np.where((ell >= LMIN) & (ell <= LMAX), np.sqrt(pk[: ell.size]) / ct[: ell.size], 0.0)
    f = kernel_integral_1d([(1.0, 0, w, w)], LOUT)
    n = k_normalisation(pk, ct, None, LMIN, LMAX, LOUT)
    got = _m0(full, k.convention_factor("filter"))[: LOUT + 1]
    np.testing.assert_allclose(got[1:], 1.0 / (n[1:] * f[1:]), rtol=1e-9)
    spt = _m0(full, k.convention_factor("r24_spt"))[: LOUT + 1]
    ratio = spt[1:] * n[1:]
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
    sel = (ell >= LMIN) & (ell <= LMAX)
    fbar = np.trapezoid((w**2 * ell / (2 * np.pi))[sel], ell[sel])
    np.testing.assert_allclose(ratio[0], 1.0 / fbar, rtol=1e-12)
