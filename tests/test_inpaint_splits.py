"""Inpainted split maps keep the splits' noise correlations (``docs/preprocess.md``,
"Subtraction and inpainting"; :func:`ksztri_infer.preprocess.inpaint.fill_mean_and_differences`).

Independent route: a Monte Carlo of split maps s_i = sky + n_i with known S and N (white
noise of variance N per pixel, a smooth sky of variance S). Inside the holes the
cross-split products must average to S and the auto products to S + N, as outside; filling
each split's difference independently gives S + N/m for the cross products (the test can
tell: it fails on that fill). Outside the holes the maps are the input splits.
"""

from __future__ import annotations

import numpy as np
import pytest

from ksztri_infer.flatsky import FlatSkyGeometry
from ksztri_infer.preprocess.inpaint import inpaint_splits

M_SPLITS, S, N = 4, 1.0, 4.0


def _smooth(shape, rng, fwhm_pix):
    """A smooth Gaussian field of unit variance (Gaussian kernel on the periodic grid)."""
    ky, kx = np.fft.fftfreq(shape[0])[:, None], np.fft.rfftfreq(shape[1])[None, :]
    k = np.exp(-0.5 * (2 * np.pi) ** 2 * (ky**2 + kx**2) * (fwhm_pix / 2.355) ** 2)
    f = np.fft.irfft2(np.fft.rfft2(rng.standard_normal(shape)) * k, s=shape)
    return f / f.std()


def _splits(shape, rng, fwhm_pix=6.0):
    sky = _smooth(shape, rng, fwhm_pix) * np.sqrt(S)
    return [sky + rng.standard_normal(shape) * np.sqrt(N) for _ in range(M_SPLITS)]


def _cross_and_auto(maps, sel):
    cross = np.mean([(maps[i] * maps[j])[sel].mean() for i in range(M_SPLITS) for j in range(i)])
    auto = np.mean([(mp * mp)[sel].mean() for mp in maps])
    return cross, auto


def _check(cross, auto, n_pix):
    # MC error of a cross product ≈ sqrt((S + N)² / (pairs · pixels)); generous 5σ + a 5% floor
    err = 5 * (S + N) / np.sqrt(6 * n_pix) + 0.05 * S
    assert cross == pytest.approx(S, abs=err)
    assert cross < S + 0.5 * N / M_SPLITS  # the independent-fill bias S + N/m is excluded
    assert auto == pytest.approx(S + N, rel=0.05)


def test_flat_inpainted_splits_keep_cross_split_power_in_the_holes():
    g = FlatSkyGeometry((256, 256), 0.5)
    rng = np.random.default_rng(1)
    c = np.arange(20, 240, 24)
    iy, ix = (v.ravel() for v in np.meshgrid(c, c, indexing="ij"))
    yy, xx = np.mgrid[:256, :256]
    inside = np.zeros(g.shape, bool)
    for a, b in zip(iy, ix):
        inside |= (yy - a) ** 2 + (xx - b) ** 2 < (2.5 / 0.5) ** 2  # 2.5′ of the 4′ fill
    crosses, autos = [], []
    for k in range(3):
        splits = _splits(g.shape, rng)
        out = inpaint_splits(g, splits, iy, ix, 4.0, 4.0, np.random.default_rng(10 + k))
        far = np.ones(g.shape, bool)
        for a, b in zip(iy, ix):
            far &= (yy - a) ** 2 + (xx - b) ** 2 > (4.5 / 0.5) ** 2
        for s, o in zip(splits, out):
            np.testing.assert_allclose(o[far], s[far], rtol=0, atol=1e-12)
        x, a = _cross_and_auto(out, inside)
        crosses.append(x)
        autos.append(a)
    _check(np.mean(crosses), np.mean(autos), 3 * inside.sum())
    np.testing.assert_allclose(np.mean(out, axis=0)[inside].mean(), np.mean(splits, axis=0)[inside].mean(),
                               atol=1.0)  # sanity: the fill is a map of the same sky


def test_car_inpainted_splits_keep_cross_split_power_in_the_holes():
    pytest.importorskip("pixell")
    from ksztri_infer.preprocess.sources import FilterSettings
    from ksztri_infer.preprocess.sphere_filter import angular_distance, pixel_radec
    from ksztri_infer.preprocess.sphere_inpaint import inpaint_splits_car
    from ksztri_infer.preprocess.sphere_sources import car_search
    from ksztri_infer.sphere import CarGeometry

    geom = CarGeometry.from_footprint(2.0, [-2.0, 2.0], [0.0, 4.0], lmax=1500)
    rng = np.random.default_rng(3)
    ell = np.arange(geom.lmax + 1.0)
    cl = np.exp(-((ell / 300.0) ** 2))
    cl[:2] = 0
    sky = np.asarray(geom.harm2map(geom.gaussian_harm(cl, rng)))
    sky *= np.sqrt(S) / sky.std()
    # white noise of variance N per pixel (the pixel areas differ by < 0.1% within ±2°)
    splits = [sky + rng.standard_normal(geom.shape) * np.sqrt(N) for _ in range(M_SPLITS)]
    search = car_search(geom, FilterSettings(), np.ones(geom.shape))
    c = np.arange(12, geom.shape[0] - 11, 12)
    iy, ix = (v.ravel().astype(float) for v in np.meshgrid(c, c, indexing="ij"))
    out, _ = inpaint_splits_car(search, splits, iy, ix, 6.0, 4.0, np.random.default_rng(8))
    dec, ra = pixel_radec(geom, *np.mgrid[: geom.shape[0], : geom.shape[1]])
    cdec, cra = pixel_radec(geom, iy, ix)
    dist = np.min([angular_distance(dec, ra, d, r) for d, r in zip(cdec, cra)], axis=0) / np.radians(1 / 60)
    inside = dist < 4.0
    x, a = _cross_and_auto(out, inside)
    _check(x, a, inside.sum())
    far = dist > 7.0
    for s, o in zip(splits, out):
        np.testing.assert_allclose(o[far], s[far], rtol=0, atol=1e-12)
