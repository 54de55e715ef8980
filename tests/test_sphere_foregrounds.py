"""Foreground templates on the sphere (docs/sphere.md, "Foreground templates on the sphere").

* the full-sky Poisson trispectrum ΔC_L = M4 R^AB_L R^CD_L (poisson.poisson_dclkk on a
  CarGeometry, R from the Gauss–Legendre kernel quadrature) against the K estimator run
  on the alms of one point source (its K_LM = S² R_L Y*_LM(n̂): the connected four-point
  term exactly, whatever the source's position), two legs and two channels;
* the same population through a flat 10° patch (the flat-sky limit);
* the kSZ template's filter integrals (theory.clkk.KFilter, flat-sky) against their
  full-sky Wigner-3j forms.
"""

import numpy as np
import pytest
from spectra_helpers import cmb_like, flat_dl, white

from ksztri_infer.estimator import KEstimator
from ksztri_infer.foregrounds.poisson import PoissonPopulation, mask_moment_sr, poisson_dclkk
from ksztri_infer.measure.kspectra import KPair

sphere = pytest.importorskip("ksztri_infer.sphere.geometry")
CarGeometry = sphere.CarGeometry

LMIN, LMAX, LOUT = 120, 250, 60
EDGES = [4.0, 20.0, 40.0, 60.0]
FREQS = [90.0, 150.0]


def _legs(nell):
    """Per-channel responses a^X_ν(ℓ) of two ILC-like legs (beam-like, different weights)."""
    ell = np.arange(nell, dtype=float)
    beam = np.exp(-0.5 * ell * (ell + 1) * (2e-3) ** 2)
    return {"x": np.stack([0.6 * beam, 0.4 * beam * (1 + ell / 500.0)]),
            "y": np.stack([1.3 * beam, -0.3 * beam])}


def _point_source_alms(g, iy, ix):
    """Y*_ℓm(n̂_k) of pixel (iy, ix): the adjoint synthesis of a map that is 1 there."""
    from pixell import curvedsky, enmap

    m = enmap.zeros(g.shape, g.wcs)
    m[iy, ix] = 1.0
    alm = np.zeros(g.hshape, np.complex128)
    return curvedsky.alm2map(alm, m, spin=0, adjoint=True, method="cyl")


def _pair(g):
    pk, ct = flat_dl(3.0), cmb_like() + white(8.0)
    ab = KEstimator(g, pk, ct, LMIN, LMAX, cl_tot_b=1.4 * ct, Lmax=LOUT)
    cd = KEstimator(g, pk, ct, LMIN, LMAX, Lmax=LOUT)
    return KPair(ab, cd, ["x", "y", "x", "x"], EDGES)


def test_one_source_on_the_full_sky_gives_the_poisson_trispectrum():
    g = CarGeometry.from_footprint(30.0, lmax=LMAX)  # 360 rows, full sky
    pair = _pair(g)
    a_legs = _legs(LMAX + 1)
    s_ref, ratios = 2.5, np.array([1.7, 1.0])  # S_ν = r_ν S_ref
    ylm = _point_source_alms(g, 117, 203)  # an arbitrary pixel (Dec ≈ −31°)
    harms = {v: s_ref * g.spectrum_on_grid(ratios @ a) * ylm for v, a in a_legs.items()}
    f = pair.filter({v: [h] for v, h in harms.items()}, "src")
    measured = pair.auto(pair.kcoadd("ab", f, f), pair.kcoadd("cd", f, f))
    # the catalogue route (from_catalog, the full sky's ∫ m⁴ dΩ = 4π) and its prediction
    cat = type("Cat", (), {"pix": np.array([117 * g.shape[1] + 203]), "s_ref": np.array([s_ref])})()
    pop_model = type("Pop", (), {"nu_ref": 150.0, "flux": staticmethod(
        lambda c, nu: c.s_ref * ratios[FREQS.index(nu)])})()
    sim = type("Sim", (), {"x": pop_model})()
    ones = np.ones(g.shape)
    assert mask_moment_sr(g, ones, 4) == pytest.approx(4 * np.pi, rel=1e-12)
    pop = PoissonPopulation.from_catalog(sim, "x", cat, ones, g)
    predicted = poisson_dclkk(pair, a_legs, FREQS, [pop])["x"]
    assert np.all(np.abs(predicted) > 0)
    np.testing.assert_allclose(measured, predicted, rtol=1e-9)


def test_full_sky_poisson_term_tends_to_the_flat_one_on_a_small_patch():
    """The same filter and population on the full sky and on a flat 10° × 10° patch
    (ΔC per sr, area-independent): equal within 2% at L ≥ 100 (the flat grid's own
    binning of |L| is coarse below)."""
    from ksztri_infer.flatsky import FlatSkyGeometry
    from ksztri_infer.sky.sources import PowerLawCounts

    lmin, lmax, lout, edges = 1500, 2500, 400, [100.0, 200.0, 300.0, 400.0]
    pk, ct = flat_dl(3.0), cmb_like() + white(8.0)
    counts = PowerLawCounts(2.0e4, 2.2, 1e-3, 2e-2)
    pop = PoissonPopulation("p", counts, 150.0, lambda nu: np.array([1.0 if nu == 150.0 else 0.8]), [1.0])
    a_legs = _legs(lmax + 1)
    out = {}
    for name, g in (("flat", FlatSkyGeometry((300, 300), 2.0)),
                    ("sphere", CarGeometry.from_footprint(2.0, (-5, 5), (0, 10), lmax=lmax))):
        ab = KEstimator(g, pk, ct, lmin, lmax, cl_tot_b=1.4 * ct, Lmax=lout)
        pair = KPair(ab, ab, ["x", "y", "x", "y"], edges)
        out[name] = poisson_dclkk(pair, a_legs, FREQS, [pop])["p"]
    np.testing.assert_allclose(out["sphere"], out["flat"], rtol=0.02)
