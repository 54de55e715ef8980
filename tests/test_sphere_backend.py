"""The curved-sky backend ``ksztri_infer.sphere.CarGeometry`` beyond the conformance test.

``docs/sphere.md``, "Backend (CarGeometry)". Independent routes: scipy's Y_ℓm summed
over pixels, healpy's alm indexing, analytic band areas (2π(sin δ₁ − sin δ₀)), numpy's FFT
of the pixel array, brute-force Wigner-3j sums (``sphere_helpers``), Monte Carlo.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import sph_harm_y
from sphere_helpers import brute_kernel_sum

from ksztri_infer.estimator import kernels as kn
from ksztri_infer.seeding import stream
from ksztri_infer.sphere import CarGeometry
from ksztri_infer.sphere import alm as almlib


def _cl(lmax):
    ell = np.arange(lmax + 1, dtype=float)
    cl = 1.0 / (1.0 + ell) ** 1.5
    cl[0] = 0.0
    return cl


def _brute_alm(g, m, lmax):
    """Σ_i a_i Y*_ℓm(n̂_i) T_i over the pixels (scipy Y_ℓm, pixell pixel areas)."""
    dec, ra = (np.radians(a) for a in g.dec_ra())
    D, R = np.meshgrid(dec, ra, indexing="ij")
    ell, em = almlib.lm_arrays(lmax)
    y = sph_harm_y(ell[:, None], em[:, None], (np.pi / 2 - D).ravel()[None, :], R.ravel()[None, :])
    return np.conj(y @ (np.asarray(g.pixel_areas()) * np.asarray(m)).ravel())


# ----------------------------------------------------------------- indexing
def test_alm_indexing_matches_healpy():
    hp = pytest.importorskip("healpy")
    for lmax in (0, 1, 7, 30):
        ell, m = almlib.lm_arrays(lmax)
        hl, hm = hp.Alm.getlm(lmax)
        assert np.array_equal(ell, hl) and np.array_equal(m, hm)
        assert np.array_equal(almlib.alm_index(ell, m, lmax), hp.Alm.getidx(lmax, hl, hm))
        assert almlib.lmax_of(almlib.nalm(lmax)) == lmax
    with pytest.raises(ValueError, match="not an alm array"):
        almlib.lmax_of(7)


def test_transfer_crops_and_pads_between_band_limits():
    a = np.arange(almlib.nalm(9)) + 1j
    small = almlib.transfer(a, 9, 5)
    ell, m = almlib.lm_arrays(5)
    assert np.array_equal(small, a[almlib.alm_index(ell, m, 9)])
    back = almlib.transfer(small, 5, 9)
    l9 = almlib.lm_arrays(9)[0]
    assert np.array_equal(back[l9 <= 5], a[l9 <= 5]) and not back[l9 > 5].any()


# --------------------------------------------------------------- transforms
def test_full_sky_round_trip_recovers_band_limited_alms():
    lmax = 40
    g = CarGeometry.from_footprint(10800 / 80, lmax=lmax)  # pixel Nyquist 80 = 2 lmax
    assert g.fullsky and g.shape == (80, 160) and g.pixel_nyquist >= 2 * lmax
    h = g.gaussian_harm(np.ones(lmax + 1), stream(3, "roundtrip"))
    m = g.harm2map(h)
    assert m.dtype == np.float64 and hasattr(m, "wcs") and h.dtype == np.complex128
    back = g.map2harm(m)
    assert np.max(np.abs(back - h)) < 1e-8 * np.max(np.abs(h))
    # the quadrature projection needs N > 2 lmax rows (Fejér-1: degree < N exact)
    q = CarGeometry.from_footprint(10800 / 81, lmax=lmax)
    assert np.max(np.abs(q.map2harm(q.harm2map(h), quadrature=True) - h)) < 1e-8 * np.max(np.abs(h))
    assert np.max(np.abs(g.map2harm(m, quadrature=True) - h)) > 1e-6 * np.max(np.abs(h))


def test_band_map2alm_is_the_pixel_area_weighted_sum():
    g = CarGeometry.from_footprint(10800 / 40, [-40, 25], [300, 60], lmax=12)
    assert not g.fullsky
    m = g.harm2map(g.gaussian_harm(_cl(12), stream(3, "band")))
    np.testing.assert_allclose(g.map2harm(m), _brute_alm(g, m, 12), rtol=0, atol=1e-12 * np.abs(m).max())


def test_ra_range_wraps_through_zero():
    full = CarGeometry.from_footprint(10800 / 64, lmax=20)
    h = full.gaussian_harm(_cl(20), stream(3, "wrap"))
    fm = full.harm2map(h)
    fdec, fra = full.dec_ra()
    for ra_range, span in (([350, 10], (-10, 10)), ([170, 190], (170, 190)), ([-20, 15], (-20, 15))):
        g = CarGeometry.from_footprint(10800 / 64, [-30, 30], ra_range, lmax=20)
        dec, ra = g.dec_ra()
        assert np.all(np.diff(ra) < 0)  # continuous, decreasing along x as in pixell
        assert span[0] - 1e-9 <= ra.min() and ra.max() <= span[1] + 1e-9
        assert ra.size == np.floor(span[1] / 2.8125) - np.ceil(span[0] / 2.8125) + 1  # centres at kΔ
        rows = np.searchsorted(fdec, dec)
        cols = [int(np.argmin(np.abs((fra - r + 180) % 360 - 180))) for r in ra]
        np.testing.assert_allclose(g.harm2map(h), fm[np.ix_(rows, cols)], rtol=0, atol=1e-12)
        np.testing.assert_allclose(g.map2harm(g.harm2map(h)), _brute_alm(g, g.harm2map(h), 20),
                                   rtol=0, atol=1e-11)
    with pytest.raises(ValueError, match="empty"):
        CarGeometry.from_footprint(10800 / 64, None, [10, 10])


def test_geometry_from_a_map_and_bad_inputs():
    from pixell import enmap

    g = CarGeometry.from_footprint(30.0, [-20, 20], [0, 40])
    assert g.lmax == 359 and g.nyquist == 359 and g.res_arcmin == 30.0
    m = enmap.zeros(g.shape, g.wcs)
    assert CarGeometry.from_map(m).same_grid(g) and CarGeometry(m.shape, m.wcs).grid_key == g.grid_key
    ell = np.array([0, 5, 359, 359])
    casimir_alm = g.factors_on_grid(g.casimir)  # ℓ(ℓ+1) on the factor grid, spread to the alms
    assert np.array_equal(casimir_alm[almlib.alm_index(ell, [0, 3, 0, 359], 359)], ell * (ell + 1.0))
    assert "lmax=359" in g.grid_token and CarGeometry(g.shape, g.wcs, 100).grid_key != g.grid_key
    # a Clenshaw–Curtis full-sky map from elsewhere (pole rows) is full sky too: exact 2d transforms
    shape, wcs = enmap.fullsky_geometry(res=np.pi / 40, variant="cc")
    cc = CarGeometry(shape, wcs)
    assert cc.fullsky and cc.lmax == 39 and cc.footprint_area_sr == pytest.approx(4 * np.pi, rel=1e-12)
    h = cc.gaussian_harm(np.ones(40), stream(2, "cc"))
    assert np.abs(cc.map2harm(cc.harm2map(h)) - h).max() < 1e-12
    assert cc.resampled(20).fullsky
    with pytest.raises(ValueError, match="whole number of rows"):
        CarGeometry.from_footprint(7.0)
    with pytest.raises(ValueError, match="exceeds"):
        CarGeometry.from_footprint(10800 / 32, lmax=32)
    with pytest.raises(ValueError, match="holds no pixel"):
        CarGeometry.from_footprint(600.0, [1, 2])


# ------------------------------------------------------------- areas and w_n
def test_pixel_areas_and_wn_against_the_analytic_band_area():
    d0, d1 = -50.0, 20.0  # pixel edges at multiples of 0.5° from the pole: the band is exact
    g = CarGeometry.from_footprint(30.0, [d0 + 0.25, d1 - 0.25])
    exact = 2 * np.pi * (np.sin(np.radians(d1)) - np.sin(np.radians(d0)))
    assert g.footprint_area_sr == pytest.approx(exact, rel=1e-12)
    ones = np.ones(g.shape)
    assert g.wn(ones, 1) == pytest.approx(exact / (4 * np.pi), rel=1e-12)
    assert g.wn(0.5 * ones, 2) == pytest.approx(0.25 * exact / (4 * np.pi), rel=1e-12)
    full = CarGeometry.from_footprint(60.0)
    assert full.footprint_area_sr == pytest.approx(4 * np.pi, rel=1e-12)


# ------------------------------------------------------------ random fields
def test_gaussian_alms_have_the_stated_distribution():
    g = CarGeometry.from_footprint(10800 / 16, lmax=15)
    cl = 1.0 + np.arange(16.0)
    n = 2000
    draws = np.array([g.gaussian_harm(cl, stream(5, "mc", i)) for i in range(n)])
    c = g.spectrum_on_grid(cl)
    m0 = g.mmap == 0
    assert not draws[:, 0].any() and not draws[:, m0].imag.any()
    ok = (g.lmap > 0)
    tol = 5 * np.sqrt(2.0 / n)  # relative standard error of a variance estimate
    np.testing.assert_allclose((draws[:, m0 & ok].real ** 2).mean(0) / c[m0 & ok], 1.0, atol=tol)
    pos = ~m0
    np.testing.assert_allclose((draws[:, pos].real ** 2).mean(0) / (c[pos] / 2), 1.0, atol=tol)
    np.testing.assert_allclose((draws[:, pos].imag ** 2).mean(0) / (c[pos] / 2), 1.0, atol=tol)
    # per-ℓ power of all draws within cosmic variance
    per_l = np.array([g.ell_average(g.power(d)) for d in draws[:200]]).mean(0)
    sig = cl * np.sqrt(2.0 / (200 * (2 * np.arange(16) + 1)))
    assert np.all(np.abs(per_l[1:] - cl[1:]) < 5 * sig[1:])


# --------------------------------------------------------------- resolution
def test_resampled_and_transfer_keep_the_sky():
    g = CarGeometry.from_footprint(10800 / 120, [-30, 30], [340, 40], lmax=60)
    t = g.resampled(20)
    assert t.lmax == 20 and t.pixel_nyquist >= 21 and t.nrows_fullsky < g.nrows_fullsky
    r = g.resampled(60)
    assert r.resampled(60) is r and r.nrows_fullsky == 64
    dec_g, dec_t = g.dec_ra()[0], t.dec_ra()[0]
    assert abs(dec_t.min() - dec_g.min()) <= 0.5 * 10800 / 22 / 60 and abs(dec_t.max() - dec_g.max()) <= 9
    h = g.gaussian_harm(_cl(18), stream(6, "res"))
    ht = g.transfer_harm(h, t)
    assert ht.shape == t.hshape and np.array_equal(t.transfer_harm(ht, g), h)
    # the same band-limited field evaluated on both grids' pixels
    full = CarGeometry.from_footprint(10800 / 120, lmax=60)
    ft = CarGeometry.from_footprint(10800 / t.nrows_fullsky, lmax=20)
    np.testing.assert_allclose(ft.map2harm(ft.harm2map(full.transfer_harm(h, ft))), ht, rtol=0, atol=1e-12)


def test_estimator_grid_products_are_exact_and_the_flat_rule_is_not():
    g = CarGeometry.from_footprint(10800 / 64, lmax=30)
    lmax, Lmax = 12, 8
    w = g.estimator_grid(lmax, Lmax)
    assert w.pixel_nyquist >= 2 * lmax + Lmax + 1 and w.out_lmax == Lmax and w.lmax == lmax
    x = g.gaussian_harm(_cl(lmax), stream(7, "x"))
    y = g.gaussian_harm(_cl(lmax), stream(7, "y"))
    fine = CarGeometry.from_footprint(10800 / 120, lmax=lmax)
    ref = fine.map2harm(fine.harm2map(g.transfer_harm(x, fine)) * fine.harm2map(g.transfer_harm(y, fine)),
                        lmax=Lmax, quadrature=True)
    one = kn.Factor("1", np.ones(w.hshape))
    got = w.combine_legs((kn.Term(one, one),), w.leg_maps([one], g.transfer_harm(x, w)),
                         w.leg_maps([one], g.transfer_harm(y, w)))
    sel = w.lmap <= Lmax
    np.testing.assert_allclose(got[sel], ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert not got[~sel].any()
    # a band footprint keeps its footprint on the estimator grid (pseudo-alms of the product)
    band = CarGeometry.from_footprint(10800 / 64, [-30, 30], [330, 30], lmax=30)
    wb = band.estimator_grid(lmax, Lmax)
    (d0, d1), (b0, b1) = (lambda d, r: ((d.min(), d.max()), (r.min(), r.max())))(*band.dec_ra())
    dec_w, ra_w = wb.dec_ra()
    assert not wb.fullsky and wb.out_lmax == Lmax
    assert d0 - 2 <= dec_w.min() and dec_w.max() <= d1 + 2 and b0 - 2 <= ra_w.min() and ra_w.max() <= b1 + 2
    oneb = kn.Factor("1", np.ones(wb.hshape))
    la, lb = wb.leg_maps([oneb], g.transfer_harm(x, wb)), wb.leg_maps([oneb], g.transfer_harm(y, wb))
    got_b = wb.combine_legs((kn.Term(oneb, oneb),), la, lb)
    want_b = _brute_alm(wb, la[oneb.key] * lb[oneb.key], Lmax)
    np.testing.assert_allclose(got_b[wb.lmap <= Lmax], want_b, rtol=0, atol=1e-12 * np.abs(want_b).max())
    # the flat rule's grid (pixel Nyquist lmax + Lmax/2 + 1) aliases the product
    bad = CarGeometry.from_footprint(10800 / (lmax + Lmax // 2 + 1), lmax=lmax)
    prod = bad.harm2map(g.transfer_harm(x, bad)) * bad.harm2map(g.transfer_harm(y, bad))
    assert np.abs(bad.map2harm(prod, lmax=Lmax, quadrature=True) - ref).max() > 1e-3 * np.abs(ref).max()


# ---------------------------------------------------------------- estimators
def _kernel(w, lmax):
    fa = _cl(lmax)
    fb = np.exp(-np.arange(lmax + 1) / 5.0)
    return fa, fb, kn.Factor("a", w.spectrum_on_grid(fa)), kn.Factor("b", w.spectrum_on_grid(fb))


def test_fieldless_legs_are_correlation_functions_and_give_the_kernel_integral():
    g = CarGeometry.from_footprint(10800 / 48, lmax=20)
    w = g.estimator_grid(10, 9)
    fa, fb, pa, pb = _kernel(w, 10)
    kernel = (kn.Term(pa, pb, weight=0.7), kn.Term(pb, pb, weight=-0.2, lcasimir=1))
    comb = w.combine_legs(kernel, w.leg_maps([pa, pb]), w.leg_maps([pb]))
    L = np.arange(10.0)
    m0 = w.mmap == 0
    assert np.abs(comb[~m0]).max() < 1e-12 * np.abs(comb).max()
    il = comb[: w.lmax + 1].real[:10] / np.sqrt((2 * L + 1) / (4 * np.pi))
    ref = (0.7 * brute_kernel_sum(lambda a, b, _: fa[a] * fb[b], 10, 10, 9)
           - 0.2 * L * (L + 1) * brute_kernel_sum(lambda a, b, _: fb[a] * fb[b], 10, 10, 9))
    np.testing.assert_allclose(il, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    ki = w.kernel_integral(kernel)
    np.testing.assert_allclose(ki[w.lmap <= 9], ref[w.lmap[w.lmap <= 9].astype(int)], rtol=1e-10,
                               atol=1e-12 * np.abs(ref).max())
    assert not ki[w.lmap > 9].any()


def test_legs_reject_anisotropic_kernels():
    w = CarGeometry.from_footprint(10800 / 32, lmax=10)
    a = kn.Factor("a", w.spectrum_on_grid(_cl(10)))
    with pytest.raises(ValueError, match="mono"):
        w.leg_maps([kn.Factor("lx", a.values, (1, 0))])
    with pytest.raises(ValueError, match="lmono"):
        w.combine_legs((kn.Term(a, a, (1, 0)),), {a.key: np.ones(w.shape)}, {a.key: np.ones(w.shape)})
    with pytest.raises(ValueError, match="not isotropic"):
        w.kernel_integral((kn.Term(kn.Factor("m", w.mmap.astype(float)), a),))


# ---------------------------------------------------------- Fourier-mode mask
def test_apply_fourier_mask_against_numpy_fft():
    g = CarGeometry.from_footprint(60.0, [-40, 10], [20, 120], lmax=100)
    m = np.asarray(g.harm2map(g.gaussian_harm(_cl(100), stream(8, "fm"))))
    lx_cut, ly_cut = 90.0, 50.0
    got = g.apply_fourier_mask(m, lx_cut, ly_cut)
    dec, _ = g.dec_ra()
    step = np.radians(1.0)
    d0, d1 = np.radians(dec.min()) - step / 2, np.radians(dec.max()) + step / 2
    mean_cos = (np.sin(d1) - np.sin(d0)) / (d1 - d0)  # the RA scale of the CAR pixel grid
    ly = 2 * np.pi * np.fft.fftfreq(g.shape[0], step)
    lx = 2 * np.pi * np.fft.fftfreq(g.shape[1], step * mean_cos)
    keep = (np.abs(ly)[:, None] >= ly_cut) & (np.abs(lx)[None, :] >= lx_cut)
    ref = np.fft.ifft2(np.fft.fft2(m) * keep).real
    assert 0 < keep.mean() < 1
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(m).max())
    with pytest.raises(ValueError, match="apply_fourier_mask"):
        g.fourier_mask()


def test_smooth_power_averages_over_m_then_smooths_in_ell():
    g = CarGeometry.from_footprint(10800 / 32, lmax=30)
    p = (1.0 + g.lmap) * (1.0 + np.cos(g.mmap))
    mean_l = np.array([np.sum(((1.0 + np.cos(np.arange(-ell, ell + 1))) * (1.0 + ell))) / (2 * ell + 1)
                       for ell in range(31)])
    np.testing.assert_allclose(g.smooth_power(p, 1e-3), mean_l[g.lmap.astype(int)], rtol=1e-12)
    s = g.smooth_power(np.where(g.lmap == 15, 1.0, 0.0), 2.0)
    prof = s[g.mmap == 0]
    assert prof.argmax() == 15 and np.isclose(prof[13] / prof[15], np.exp(-0.5), rtol=1e-6)


def test_band_map2harm_in_place_equals_the_weighted_sum():
    """``overwrite=True`` (the estimator's products: areas multiplied in place, then the
    adjoint synthesis) gives the same alms as the default band transform."""
    g = CarGeometry.from_footprint(60.0, [-40, 30], [350, 80], lmax=60)
    rng = np.random.default_rng(7)
    m = rng.normal(size=g.shape)
    ref = g.map2harm(m.copy(), lmax=40)
    got = g.map2harm(m.copy(), check=False, lmax=40, quadrature=True, overwrite=True)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
