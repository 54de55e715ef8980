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


def test_ksz_template_filter_integrals_are_the_full_sky_ones():
    """``ksztri templates ksz``'s filter (theory.clkk.KFilter: flat-sky ∫ l dl/2π and the
    polar 2D response) against the full-sky forms: the squeezed dK/dz ratio with
    Σ (2ℓ+1)/4π, and the finite-L response N_L Σ (3j)² W W ½(S₁ + S₂) with the sphere's
    N_L — equal within 3·10⁻⁴ in every default L bin (20 ≤ L ≤ 1000)."""
    from ksztri_infer.sphere.normalisation import kernel_integral
    from ksztri_infer.theory.templates import KSZTemplateModel

    f = KSZTemplateModel().filter
    lo, hi = f.lmin, f.lmax
    ell = np.arange(hi + 1.0)
    W, u = np.zeros(hi + 1), np.zeros(hi + 1)
    W[lo:], u[lo:] = f.W, f.u[lo : hi + 1]
    L = np.array([30, 85, 175, 350, 625, 1000])
    n_inv = kernel_integral(((1.0, 0, u * W, u * W),), int(L[-1]), hi)[L]
    modes = (2 * ell + 1) / (4 * np.pi)
    for s in (u**2, u**2 * (ell / 3500.0) ** 1.5):  # separable, and a tilted dC/dz
        squeezed_full = np.sum(modes * W**2 * s) / np.sum(modes * W**2 * u**2)
        squeezed_flat = f.w2_integral(s[lo : hi + 1]) / f.n0_inv
        assert abs(squeezed_full / squeezed_flat - 1) < 1e-5
        num = kernel_integral(((0.5, 0, W * s, W), (0.5, 0, W, W * s)), int(L[-1]), hi)[L]
        np.testing.assert_allclose(num / n_inv / squeezed_full, f.response_ratio(s, L), rtol=3e-4)


def _taper(x, lo, hi, width):
    """Smoothstep edge taper of a coordinate (1 inside, 0 at the edges, ``width`` wide)."""
    t = np.clip(np.minimum(x - lo, hi - x) / width, 0, 1)
    return t**2 * (3 - 2 * t)


@pytest.mark.slow
def test_poisson_sources_on_a_masked_car_sky_through_the_template_flow():
    """Monte Carlo: 2000 sources (exponential fluxes) at random pixels of a 20° × 20° CAR
    band, beamed per leg, masked (3° tapers); ΔC of component_spectra (per-sky Gaussian
    mean field of alms, own-power N0 removed, / w4) against each sky's realised Poisson
    term (from_catalog: m_k⁴ S_k⁴ / ∫ m⁴ dΩ through M4 R^AB R^CD): |z| < 4 per bin and
    the pooled ratio within 30 % (the N0 removed is ≈ 12 % of the signal)."""
    from ksztri_infer.foregrounds.spectra import ComponentK, component_spectra
    from ksztri_infer.seeding import stream

    lmin, lmax, lout, edges = 500, 1000, 200, [40.0, 80.0, 120.0, 160.0, 200.0]
    g = CarGeometry.from_footprint(6.0, (-10, 10), (0, 20), lmax=1200)
    dec, ra = g.dec_ra()
    mask = _taper(dec, -10, 10, 3.0)[:, None] * _taper(ra, 0, 20, 3.0)[None, :]
    ell = np.arange(g.lmax + 1.0)
    beam = np.exp(-0.5 * ell * (ell + 1) * np.radians(2.0 / 60 / 2.355) ** 2)
    a_legs = {"x": beam[None, :], "y": (0.7 * beam * (1 + ell / 2000))[None, :]}
    pk, ct = flat_dl(3.0), cmb_like() + white(8.0)
    pair = KPair(KEstimator(g, pk, ct, lmin, lmax, cl_tot_b=1.3 * ct, Lmax=lout),
                 KEstimator(g, pk, ct, lmin, lmax, Lmax=lout), ["x", "y", "x", "x"], edges)
    areas = np.asarray(g.pixel_areas()).ravel()
    sim = type("Sim", (), {"x": type("Pop", (), {"nu_ref": 150.0,
                                                 "flux": staticmethod(lambda c, nu: c.s_ref)})()})()
    harms, realised, n_sky = [], [], 6
    for i in range(n_sky):
        rng = stream(3, "test", "sphere-poisson", i)
        pix, s = rng.integers(0, mask.size, 2000), rng.exponential(1.0, 2000)
        m = np.zeros(mask.size)
        np.add.at(m, pix, s / areas[pix])  # δ-sources: Σ_i a_i Y*(n̂_i) T_i = S Y*(n̂_k)
        alm = g.map2harm(m.reshape(g.shape))
        harms.append({v: g.map2harm(g.harm2map(alm * g.spectrum_on_grid(r[0])) * mask)
                      for v, r in a_legs.items()})
        cat = type("Cat", (), {"pix": pix, "s_ref": s})()
        pop = PoissonPopulation.from_catalog(sim, "x", cat, mask, g)
        realised.append(poisson_dclkk(pair, a_legs, [150.0], [pop])["x"])
    ck = ComponentK(pair, g.wn(mask, 2), g.wn(mask, 4), 2.0, mask=mask, n_mf=4, seed=3, name="x")
    got = component_spectra(ck, harms, list(range(n_sky)))
    diff = got["samples"] - np.array(realised)
    z = diff.mean(0) / (diff.std(0, ddof=1) / np.sqrt(n_sky))
    assert np.all(np.abs(z) < 4), z
    assert got["samples"].sum() / np.sum(realised) == pytest.approx(1.0, abs=0.3)
    assert np.all(got["n0"] > 0)


@pytest.mark.slow
def test_estimator_templates_on_car_gaussian_residuals_are_null():
    """The template driver's per-estimator step (templates.estimator_pair and
    estimator_templates: the measurement's builder, ΔC with per-sky alm mean field and
    own-power N0, ΔA, cross terms, filter record) on a CAR analysis grid, MV and a
    lensing-hardened estimator with a second leg variant: Gaussian masked residuals have
    no connected four-point term, so every bin is consistent with 0 (|z| < 4)."""
    from ksztri_infer.foregrounds import templates as tp
    from ksztri_infer.foregrounds.config import validate_foreground_config
    from ksztri_infer.foregrounds.inputs import AnalysisGrid, ResidualSet, SkySet, filter_inputs
    from ksztri_infer.seeding import stream

    cfg = validate_foreground_config({
        "lmin": 500, "lmax": 1000, "L_edges": [40.0, 120.0, 200.0], "fourier_mask": {"enabled": False},
        "subtract": False, "n_mf": 2,
        "estimators": [{"name": "mv", "legs": ["mv"] * 4},
                       {"name": "one_lh", "legs": ["mv", "nl", "mv", "mv"], "hardening": "lensing"}]})
    g = CarGeometry.from_footprint(6.0, (-10, 10), (0, 20), lmax=1200)
    dec, ra = g.dec_ra()
    mask = _taper(dec, -10, 10, 3.0)[:, None] * _taper(ra, 0, 20, 3.0)[None, :]
    grid = AnalysisGrid(g, g, mask, g.wn(mask, 2), g.wn(mask, 4), None)
    ct = cmb_like() + white(8.0)
    cl_tot = {"mv": ct[:3000], "nl": 1.3 * ct[:3000]}
    res = ResidualSet(("total",))
    for i in range(3):
        rng = stream(5, "test", "sphere-fg-null", i)
        h = {v: g.map2harm(g.harm2map(g.gaussian_harm(ct * (1 + 0.3 * j), rng)) * mask)
             for j, v in enumerate(("mv", "nl"))}
        res.harms.append({"total": h})
    inputs = tp.TemplateInputs(cfg, SkySet(None, mask, (0, 1, 2), 0, None), grid,
                               filter_inputs(cfg, grid, cl_tot), res, tp.PoissonInputs((), (), {}, {}, {}))
    for entry in cfg.estimators:
        pair = tp.estimator_pair(entry, inputs)
        assert pair.work.kernel_form == "casimir"
        rec = tp.estimator_templates(pair, entry, inputs)
        d = rec["components"]["total"]
        assert np.all(np.isfinite(d["dclkk"])) and np.all(d["dclkk_err"] > 0)
        assert np.all(np.abs(d["dclkk"] / d["dclkk_err"]) < 4), (entry.name, d["dclkk"], d["dclkk_err"])
        assert np.all(d["n0"] > 0) and rec["filter"]["lmax"] == 1000
