"""Flat and curved backends on one 10° × 10° equatorial patch (``docs/sphere.md``,
"Flat against curved").

The flat backend's N0 (an FFT convolution on the patch's Fourier lattice) and the curved
backend's (the full-sky Wigner-3j sum) are two independent evaluations of one quantity
for L ≫ 1; the same CAR maps, modulated by a known τ, are reconstructed by both.
"""

from __future__ import annotations

import numpy as np
import pytest
from spectra_helpers import cmb_like, flat_dl, white

from ksztri_infer.estimator import KEstimator
from ksztri_infer.flatsky import Binner, FlatSkyGeometry
from ksztri_infer.seeding import stream

sphere = pytest.importorskip("ksztri_infer.sphere.geometry")
from ksztri_infer.sphere import k_normalisation  # noqa: E402

EDGES = [40, 80, 150, 250, 350, 500]


def test_n0_flat_patch_equals_full_sky_for_L_from_40():
    """N0 binned on the 10° patch's modes: flat / curved within 2% for L ≥ 40 (issue 21).

    Below L ≈ 36 = 2π/10° the patch has no modes; the full-sky N_L exists at every L ≥ 1.
    """
    lmin, lmax, lout = 3000.0, 4000.0, 500
    pk, ct = flat_dl(1.5), cmb_like() + white(10.0)
    flat = FlatSkyGeometry((600, 600), 1.0)
    k = KEstimator(flat, pk, ct, lmin, lmax, Lmax=lout)
    b = Binner(flat, EDGES)
    n0_flat = b.bin(k.n0())
    curved = 2 * k_normalisation(pk, ct, None, lmin, lmax, lout)  # N0 = 2N for identical legs
    n0_curved = b.bin(flat.spectrum_on_grid(curved))
    np.testing.assert_allclose(n0_flat, n0_curved, rtol=0.02)
    # and not trivially: the two differ by more than round-off
    assert np.max(np.abs(n0_flat / n0_curved - 1)) > 1e-8


@pytest.mark.slow
def test_injected_modulation_same_response_flat_and_curved():
    """The same CAR patch maps T = g sqrt(1 + τ): K̂×τ / τ×τ agree within 2% between the
    flat reconstruction (the pixel array as a flat periodic patch) and the curved one.

    K̂ of the unmodulated map is subtracted (the same g and noise): that removes the mean
    field, which on the sphere is the patch's mask times a constant and leaks into low L
    through the mask's harmonics (on the periodic flat patch it is a pure monopole), and
    most of the Gaussian reconstruction noise; what is left is the response to τ."""
    lmin, lmax, lout = 1500.0, 2500.0, 250
    res = 2.0
    car = sphere.CarGeometry.from_footprint(res, dec_range_deg=[-5, 5], ra_range_deg=[-5, 5],
                                            lmax=int(lmax + lout))
    flat = FlatSkyGeometry(car.shape, res)
    pk = flat_dl(30.0)
    ell = np.arange(6001.0)
    ctau = 2e-5 * np.exp(-((ell / 150.0) ** 2))
    ctau[0] = 0.0
    ctot = pk + white(3.0)
    k_c = KEstimator(car, pk, ctot, lmin, lmax, Lmax=lout)
    k_f = KEstimator(flat, pk, ctot, lmin, lmax, Lmax=lout)
    bc, bf = car.binner([40, 100, 250]), Binner(flat, [40, 100, 250])
    rng = stream(3, "test", "flat-vs-curved")
    acc = {"c": [[], []], "f": [[], []]}
    for _ in range(3):
        gm = car.harm2map(car.gaussian_harm(pk, rng))
        tau = car.harm2map(car.gaussian_harm(ctau, rng))
        nm = car.harm2map(car.gaussian_harm(white(3.0), rng))
        t = np.asarray(gm * np.sqrt(1 + tau) + nm)
        t0 = np.asarray(gm + nm)
        tau = np.asarray(tau)
        for key, geo, est, b in (("c", car, k_c, bc), ("f", flat, k_f, bf)):
            dk = est.reconstruct(geo.map2harm(t)) - est.reconstruct(geo.map2harm(t0))
            tau_h = geo.map2harm(tau)
            acc[key][0].append(b.spectrum(dk, tau_h))
            acc[key][1].append(b.spectrum(tau_h))
    ratio = {key: np.sum(v[0], axis=0) / np.sum(v[1], axis=0) for key, v in acc.items()}
    np.testing.assert_allclose(ratio["c"], ratio["f"], rtol=0.02)
    np.testing.assert_allclose(ratio["c"], 1.0, atol=0.1)
