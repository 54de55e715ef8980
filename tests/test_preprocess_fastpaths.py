"""The fast paths of source finding against the exact (old) routes they replace: fine-grid
field evaluation vs the dense Fourier sums, threshold-first peak finding vs a full maximum
filter, painted dilation vs the Euclidean distance transform, local rms vs its formula."""

import numpy as np
import pytest
from scipy import ndimage

from ksztri_infer.flatsky import ARCMIN, FlatSkyGeometry, gaussian_harm
from ksztri_infer.preprocess.matched_filter import (
    FieldEvaluator,
    MatchedFilter,
    delta_harm,
    disc_footprint,
    find_peaks,
    fit_amplitudes,
    local_rms,
    measure_noise_power,
)
from ksztri_infer.preprocess.sources import beam_grid, dilate
from ksztri_infer.sky import cmb_spectra, uk_per_jy_sr


def _filtered(shape, res, fwhm, seed=0, n_src=30):
    """Filtered harmonic field (μK CMB + white noise + sources through a ψ ∝ B/N filter)."""
    g = FlatSkyGeometry(shape, res)
    rng = np.random.default_rng(seed)
    beam = beam_grid(g, fwhm)
    u = float(uk_per_jy_sr(149.0))
    ny, nx = shape
    sy, sx = rng.uniform(0, ny, n_src), rng.uniform(0, nx, n_src)
    h = gaussian_harm(g, np.asarray(cmb_spectra().tt_lensed), rng) * beam
    h = h + g.map2harm(rng.standard_normal(shape)) * (16.0 * ARCMIN) / np.sqrt(g.pixel_area)
    h = h + delta_harm(g, sy, sx, rng.uniform(0.005, 0.1, n_src)) * beam * u
    mf = MatchedFilter(g, (beam * u)[None], measure_noise_power(g, [h]), g.lmap > 100)
    return g, mf, mf.filter_harm([h]), sy, sx


@pytest.mark.parametrize("shape,res,fwhm", [((256, 256), 0.5, 1.5), ((255, 198), (0.5, 0.6), 1.4),
                                            ((200, 240), 1.0, 2.2)])
def test_fine_grid_evaluation_matches_exact_sums(shape, res, fwhm):
    g, mf, fh, sy, sx = _filtered(shape, res, fwhm)
    rng = np.random.default_rng(1)
    y = np.concatenate([sy, rng.uniform(-3, shape[0] + 3, 40), [0.0, 5.0]])
    x = np.concatenate([sx, rng.uniform(-3, shape[1] + 3, 40), [0.0, 7.0]])
    exact = FieldEvaluator(g, fh, exact=True)
    fast = FieldEvaluator(g, fh, exact_below=0)  # always the fine-grid route
    pe, pf = exact._parts(y, x), fast._parts(y, x)
    scale = np.abs(pe).max(axis=1, keepdims=True)
    assert np.max(np.abs(pf - pe) / scale) < 1e-5  # values, gradients, Hessians
    # grid points: the fine grid contains the coarse one up to interpolation
    fmap = g.harm2map(fh)
    assert np.allclose(fast.value([0.0, 5.0], [0.0, 7.0]), fmap[[0, 5], [0, 7]], rtol=0,
                       atol=1e-5 * scale[0, 0])
    # Newton refinement to the same sub-pixel maxima and values
    iy, ix = np.round(sy), np.round(sx)
    ye, xe, ve = exact.refine(iy, ix)
    yf, xf, vf = fast.refine(iy, ix)
    assert np.max(np.abs(yf - ye)) < 1e-4 and np.max(np.abs(xf - xe)) < 1e-4
    assert np.max(np.abs(vf - ve)) < 1e-5 * np.max(np.abs(ve))
    # joint amplitudes through the kernel evaluator
    rpx = 3 * fwhm * ARCMIN / min(g.res_yx)
    a_fast, e_fast = fit_amplitudes(g, mf, fh, yf, xf, rpx)
    f_ex = exact.value(yf, xf)
    assert np.max(np.abs(fast.value(yf, xf) - f_ex)) < 1e-5 * np.max(np.abs(f_ex))
    assert np.all(np.isfinite(a_fast)) and np.all(e_fast >= 1.0)


def test_fine_grid_kernel_matches_exact():
    g, mf, _, _, _ = _filtered((256, 256), 0.5, 1.5)
    rng = np.random.default_rng(3)
    dy, dx = rng.uniform(-12, 12, 50), rng.uniform(-12, 12, 50)
    ke = FieldEvaluator(g, mf.kernel_harm.astype(complex), exact=True).value(dy, dx)
    kf = mf.kernel_evaluator.value(dy, dx)  # 50 points: the fine-grid route
    assert np.max(np.abs(kf - ke)) < 1e-7 * abs(mf.kernel_evaluator.value(0.0, 0.0)[0])


def test_few_points_use_the_exact_route():
    g, _, fh, sy, sx = _filtered((128, 128), 0.5, 1.5, n_src=5)
    ev = FieldEvaluator(g, fh)
    y, x, v = ev.refine(np.round(sy), np.round(sx))
    assert ev._fine is None  # no fine grid built for 5 points
    ye, xe, ve = FieldEvaluator(g, fh, exact=True).refine(np.round(sy), np.round(sx))
    assert np.array_equal(y, ye) and np.array_equal(v, ve)


def _peaks_reference(snr, threshold, footprint, valid=None, periodic=True):
    mx = ndimage.maximum_filter(snr, footprint=footprint, mode="wrap" if periodic else "nearest")
    cand = (snr >= mx) & (snr > threshold)
    if valid is not None:
        cand &= valid
    iy, ix = np.nonzero(cand)
    order = np.argsort(-snr[iy, ix], kind="stable")
    return iy[order], ix[order]


@pytest.mark.parametrize("periodic", [True, False])
@pytest.mark.parametrize("radius", [0.4, 1.5, 4.0])
def test_find_peaks_matches_maximum_filter(periodic, radius):
    rng = np.random.default_rng(5)
    g = FlatSkyGeometry((180, 150), (0.5, 0.7))
    snr = ndimage.gaussian_filter(rng.standard_normal(g.shape), 2.0, mode="wrap")
    snr /= snr.std()
    snr[10:13, 20:23] = 5.0  # a plateau
    snr[0, 0] = snr[-1, -1] = 6.0  # peaks at the corners (wrap vs nearest differ)
    valid = np.ones(g.shape, bool)
    valid[50:60] = False
    fp = disc_footprint(g, radius)
    for v in (None, valid):
        ref = _peaks_reference(snr, 1.5, fp, v, periodic)
        got = find_peaks(snr, 1.5, fp, v, periodic)
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])


@pytest.mark.parametrize("res,radius", [(0.5, 3.0), ((0.5, 0.7), 2.2), (1.0, 4.0), (0.5, 0.2)])
def test_dilate_matches_distance_transform(res, radius):
    rng = np.random.default_rng(7)
    g = FlatSkyGeometry((160, 140), res)
    f = ndimage.gaussian_filter(rng.standard_normal(g.shape), 2.0, mode="wrap")
    mask = np.abs(f / f.std()) > 2.5
    mask[0, :4] = mask[-1, -1] = mask[70, 0] = True  # runs touching the borders
    ry, rx = (r / ARCMIN for r in g.res_yx)
    ref = ndimage.distance_transform_edt(~mask, sampling=(ry, rx)) <= radius
    assert np.array_equal(dilate(g, mask, radius), ref)
    assert not dilate(g, np.zeros(g.shape, bool), radius).any()


def test_local_rms_matches_formula():
    g = FlatSkyGeometry((128, 160), 0.5)
    rng = np.random.default_rng(9)
    fmap = rng.standard_normal(g.shape) * np.linspace(1, 3, 160)[None, :]
    exclude = rng.random(g.shape) < 0.02
    valid = np.ones(g.shape, bool)
    valid[:, :30] = False
    for v in (None, valid):
        w = (~exclude).astype(float) * (1.0 if v is None else v)
        sig = 10.0 * ARCMIN / np.sqrt(8 * np.log(2))
        gauss = np.exp(-0.5 * g.lmap**2 * sig**2)
        num = g.harm2map(g.map2harm(fmap**2 * w) * gauss)
        den = g.harm2map(g.map2harm(w) * gauss)
        glob = np.sqrt(np.sum(fmap**2 * w) / w.sum())
        good = den > 0.05
        ref = np.sqrt(np.maximum(np.where(good, num / np.where(good, den, 1.0), glob**2), 1e-6 * glob**2))
        assert np.allclose(local_rms(g, fmap, exclude, 10.0, v), ref, rtol=1e-12, atol=0)
