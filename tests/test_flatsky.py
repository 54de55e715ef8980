"""Flat-sky core: transforms, spectra, binning, masks, beams, FITS I/O."""

import numpy as np
import pytest

from ksztri_infer.flatsky import (
    ARCMIN,
    Binner,
    FlatSkyGeometry,
    apodize,
    binned_spectrum,
    fourier_mask,
    gaussian_beam,
    gaussian_harm,
    patch_mask,
    read_map,
    smooth_binned,
    smooth_spectrum,
    spectrum_to_grid,
    wn,
    write_map,
)
from ksztri_infer.flatsky import fft as fftmod


def test_round_trip_and_parseval(rng):
    g = FlatSkyGeometry((96, 130), (1.5, 0.7))
    m = rng.standard_normal(g.shape)
    h = g.map2harm(m)
    assert h.shape == g.hshape == (96, 66)
    np.testing.assert_allclose(g.harm2map(h), m, atol=1e-12)
    # ∫ d²x T² = ∫ d²l/(2π)² |T(l)|² (full plane from the half plane)
    real_side = np.sum(m**2) * g.pixel_area
    assert g.integrate(np.abs(h) ** 2) == pytest.approx(real_side, rel=1e-12)


def test_physical_convention_matches_continuum_gaussian():
    """A Gaussian blob's transform equals its analytic continuum Fourier transform."""
    g = FlatSkyGeometry((128, 128), 0.5)
    s = 3.0 * ARCMIN
    dy, dx = g.res_yx
    y = (np.arange(128) - 64) * dy
    x = (np.arange(128) - 64) * dx
    r2 = y[:, None] ** 2 + x[None, :] ** 2
    m = np.roll(np.exp(-r2 / (2 * s**2)), (-64, -64), axis=(0, 1))
    h = g.map2harm(m)
    expect = 2 * np.pi * s**2 * np.exp(-0.5 * g.lmap**2 * s**2)
    np.testing.assert_allclose(h.real, expect, atol=1e-6 * expect.max())


def test_white_noise_level(rng):
    """σ μK-arcmin white noise gives C_ℓ = (σ · arcmin in rad)² within 3% on 512²."""
    g = FlatSkyGeometry((512, 512), 0.5)
    sigma = 20.0  # μK-arcmin
    pix_rms = sigma / 0.5  # μK per 0.5' pixel
    m = rng.standard_normal(g.shape) * pix_rms
    edges = np.linspace(500, 20000, 11)
    _, cl, counts = binned_spectrum(g, g.map2harm(m), edges=edges)
    expect = (sigma * ARCMIN) ** 2
    assert np.all(counts > 1000)
    np.testing.assert_allclose(cl, expect, rtol=0.03)


@pytest.mark.parametrize("shape", [(48, 48), (47, 49), (48, 47)])
def test_white_harm_matches_a_real_white_map(shape):
    """Direct half-plane white noise is the transform of a real map (exact round trip) with
    the statistics of map2harm(real white noise): ⟨|n|²⟩ = A Δ² on every mode, complex
    modes with equal real and imaginary variance, real self-conjugate modes."""
    from ksztri_infer.flatsky.random import white_harm

    g = FlatSkyGeometry(shape, 1.0)
    rng = np.random.default_rng(5)
    n = 600
    p2 = np.zeros(g.hshape)
    re2 = np.zeros(g.hshape)
    for _ in range(n):
        h = white_harm(g, rng)
        np.testing.assert_allclose(g.map2harm(g.harm2map(h)), h, atol=1e-12 * np.abs(h).max())
        p2 += np.abs(h) ** 2
        re2 += h.real**2
    unit = g.area * g.pixel_area
    p2, re2 = p2 / n / unit, re2 / n / unit
    # the mean over modes to 1%, every column within its sampling error
    assert abs(p2.mean() - 1) < 0.01
    assert np.all(np.abs(p2.mean(axis=0) - 1) < 6 * np.sqrt(1.0 / (n * shape[0])))
    # self-conjugate modes are real: all their variance in the real part
    selfc = [(0, 0)] + ([(shape[0] // 2, 0)] if shape[0] % 2 == 0 else [])
    for iy, ix in selfc:
        assert re2[iy, ix] == pytest.approx(p2[iy, ix])
    # elsewhere half the variance is in the real part
    inner = np.ones(g.hshape, bool)
    inner[:, 0] = False
    assert abs((re2[inner] / p2[inner]).mean() - 0.5) < 0.01


def test_compact_modes_match_the_full_transform(rng):
    """The pruned transform's compact modes equal the full map2harm's at |l| ≤ l_cut."""
    from ksztri_infer.flatsky import count_transforms
    from ksztri_infer.flatsky.compact import CompactModes

    for shape in [(96, 80), (81, 95)]:
        g = FlatSkyGeometry(shape, 2.0)
        m = rng.standard_normal(shape)
        modes = CompactModes(g, 900.0)
        full = g.map2harm(m)
        with count_transforms() as c:
            got = modes.forward(m)
        assert c.total == 1 and c.pruned == 1
        np.testing.assert_allclose(got, full[g.lmap <= 900.0], rtol=1e-12, atol=1e-12 * np.abs(full).max())
        np.testing.assert_array_equal(modes.take(full), full[g.lmap <= 900.0])
        back = modes.expand(got)
        np.testing.assert_array_equal(back[g.lmap <= 900.0], got)
        assert np.all(back[g.lmap > 900.0] == 0)
        assert modes.ncols < g.hshape[1] // 2
    with pytest.raises(ValueError, match="no mode"):
        CompactModes(FlatSkyGeometry((32, 32), 2.0), -1.0)


def test_binner_counts_and_mean(geom256):
    g = geom256
    edges = np.array([100.0, 1000.0, 3000.0, 9000.0])
    b = Binner(g, edges)
    # full-plane mode counts equal a direct count on the full FFT grid
    dly, dlx = g.fundamental
    ky = np.fft.fftfreq(256, 1 / 256)
    kx = np.fft.fftfreq(256, 1 / 256)
    lfull = np.hypot(ky[:, None] * dly, kx[None, :] * dlx)
    direct = [np.sum((lfull >= lo) & (lfull < hi)) for lo, hi in zip(edges[:-1], edges[1:])]
    np.testing.assert_array_equal(b.counts, direct)
    np.testing.assert_allclose(b.bin(np.ones(g.hshape)), 1.0)
    np.testing.assert_allclose(b.bin(g.lmap), b.mode_centers)


def test_gaussian_field_power(rng, geom256):
    g = geom256
    ell = np.arange(12000.0)
    cl = 1e-3 * (1 + (ell / 2000.0) ** 2) ** -1
    edges = np.linspace(200, 9000, 12)
    b = Binner(g, edges)
    acc = np.zeros(b.nbins)
    n = 20
    for _ in range(n):
        h = gaussian_harm(g, cl, rng)
        acc += b.spectrum(h)
    expect = b.bin(spectrum_to_grid(cl, g.lmap))
    np.testing.assert_allclose(acc / n, expect, rtol=0.03)


def test_fourier_mask_stripes(geom256):
    g = geom256
    fm = fourier_mask(g, 90, 50)
    assert fm.dtype == bool
    assert not fm[0, :].any()  # l_y = 0 row removed
    assert not fm[:, 0].any()  # l_x = 0 column removed
    sel = (np.abs(g.lxmap) >= 90) & (np.abs(g.lymap) >= 50)
    np.testing.assert_array_equal(fm, sel)
    with pytest.raises(ValueError, match="cut"):
        fourier_mask(g, -1, 50)


def test_gaussian_beam():
    b = gaussian_beam(1.5, 10000)
    sigma = 1.5 * ARCMIN / np.sqrt(8 * np.log(2))
    assert b[0] == 1.0
    assert b[3000] == pytest.approx(np.exp(-0.5 * 3000 * 3001 * sigma**2))
    # half maximum in real space at FWHM/2: the beam's 2D transform of the profile
    with pytest.raises(ValueError, match="FWHM"):
        gaussian_beam(-1.0, 10)


def test_apodized_mask_and_wn(geom256):
    g = geom256
    m = patch_mask(g, width_arcmin=20.0)
    assert m.min() == 0.0 and m.max() == 1.0
    assert np.all((m >= 0) & (m <= 1))
    # the taper reaches 1 at 20' (20 pixels) from the masked edge ring
    assert m[128, 21] == pytest.approx(1.0)
    assert 0 < m[128, 10] < 1
    # cosine profile in the distance (in pixels of 1') to the nearest masked pixel (column 0)
    assert m[128, 11] == pytest.approx(0.5 * (1 - np.cos(np.pi * 11 / 20)), abs=1e-12)
    np.testing.assert_allclose(wn(m, 2), np.mean(m**2))
    assert wn(np.ones(g.shape), 4) == 1.0
    holes = patch_mask(g, 5.0, holes=[(128.0, 128.0, 10.0)])
    assert holes[128, 128] == 0.0 and holes[128, 150] == 1.0
    with pytest.raises(ValueError, match="shape"):
        apodize(np.ones((10, 10)), g, 5.0)


def test_smooth_spectrum_keeps_polynomial():
    ell = np.arange(5000.0)
    quad = 3 + 2e-3 * ell + 1e-7 * ell**2
    np.testing.assert_allclose(smooth_spectrum(quad, 301, 2), quad, rtol=1e-10)
    noisy = quad * (1 + 0.1 * np.random.default_rng(1).standard_normal(ell.size))
    sm = smooth_spectrum(noisy, 301, 2)
    assert np.std(sm[500:4500] / quad[500:4500] - 1) < 0.02


@pytest.mark.parametrize("res", [0.5, (1.0, 0.75)])
def test_fits_round_trip(tmp_path, rng, res):
    g = FlatSkyGeometry((40, 60), res)
    m = rng.standard_normal(g.shape)
    path = tmp_path / "m.fits"
    write_map(path, m, g)
    g2, m2 = read_map(path)
    assert g2.shape == g.shape
    np.testing.assert_allclose(np.broadcast_to(g2.res_arcmin, 2), np.broadcast_to(res, 2), rtol=1e-9)
    np.testing.assert_array_equal(m2, m)
    assert not list(tmp_path.glob("*.part"))


def test_fits_tan_geometry(tmp_path):
    from astropy.io import fits
    from astropy.wcs import WCS

    w = WCS(naxis=2)
    w.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    w.wcs.cdelt = [-1 / 60.0, 1 / 60.0]
    w.wcs.crval = [30.0, -20.0]
    w.wcs.crpix = [25, 15]
    fits.PrimaryHDU(np.zeros((30, 50)), header=w.to_header()).writeto(tmp_path / "t.fits")
    g = FlatSkyGeometry.from_fits(tmp_path / "t.fits")
    assert g.shape == (30, 50)
    np.testing.assert_allclose(g.res_arcmin, 1.0, rtol=1e-6)


def test_car_away_from_equator_uses_cos_dec(tmp_path):
    from astropy.io import fits
    from astropy.wcs import WCS

    w = WCS(naxis=2)
    w.wcs.ctype = ["RA---CAR", "DEC--CAR"]
    w.wcs.cdelt = [-0.5 / 60, 0.5 / 60]
    w.wcs.crval = [0.0, 0.0]
    w.wcs.crpix = [10.5, -1199.5]  # patch centred near dec = +40 deg... roughly
    fits.PrimaryHDU(np.zeros((20, 20)), header=w.to_header()).writeto(tmp_path / "c.fits")
    g = FlatSkyGeometry.from_fits(tmp_path / "c.fits")
    _, dec = w.wcs_pix2world([[9.5, 9.5]], 0)[0]
    ry, rx = g.res_arcmin
    assert ry == pytest.approx(0.5)
    assert rx == pytest.approx(0.5 * np.cos(np.deg2rad(dec)))


def test_bad_inputs(geom256):
    g = geom256
    with pytest.raises(ValueError, match="shape"):
        g.map2harm(np.zeros((10, 10)))
    bad = np.zeros(g.shape)
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        g.map2harm(bad)
    with pytest.raises(ValueError, match="res_arcmin"):
        FlatSkyGeometry((10, 10), -1)
    with pytest.raises(ValueError, match="edges"):
        Binner(g, [10, 5])
    with pytest.raises(ValueError, match="does not exist"):
        read_map("/nonexistent/file.fits")


def test_fft_backend_and_counter():
    assert fftmod.backend_name() in ("pyfftw", "numpy")
    g = FlatSkyGeometry((32, 32), 1.0)
    with fftmod.count_transforms() as c:
        g.harm2map(g.map2harm(np.ones(g.shape)))
    assert c.total == 2


def test_transfer_between_grids_is_exact_on_common_modes(rng):
    g = FlatSkyGeometry((64, 48), 1.0)
    h = g.map2harm(rng.standard_normal(g.shape))
    small = g.resampled(2000.0)
    assert small.shape[0] < 64 and small.nyquist >= 2000
    back = small.transfer_harm(g.transfer_harm(h, small), g)
    dly, dlx = small.fundamental
    keep = (np.abs(g.lymap) < dly * small.shape[0] / 2 - 1e-6) & (
        np.abs(g.lxmap) < dlx * small.shape[1] / 2 - 1e-6
    )
    np.testing.assert_array_equal(back[keep], h[keep])
    assert np.all(back[~keep] == 0)
    big = g.resampled(1.7 * g.nyquist)
    assert big.shape[0] > 64
    up = big.harm2map(g.transfer_harm(h, big))
    # zero-padding in harmonic space is band-limited interpolation: the mean is kept
    assert up.shape == big.shape
    assert abs(up.mean() - g.harm2map(h).mean()) < 1e-12


def test_smooth_binned_recovers_steep_spectra():
    """A C_ℓ ∝ ℓ⁻² (flat D_ℓ) plus white noise survives the smoothing without undershoot."""
    ell = np.arange(6001.0)
    truth = 2 * np.pi * 100.0 / np.maximum(ell * (ell + 1), 2) + 1e-5
    centres = np.arange(20.0, 6000.0, 40.0)
    vals = np.interp(centres, ell, truth)
    sm = smooth_binned(centres, vals, 6000, window=301)
    np.testing.assert_allclose(sm[300:5850], truth[300:5850], rtol=0.01)  # half a window in
    assert np.all(sm > 0)
    assert np.all(sm[:20] == sm[20])  # held below the first centre
    lg = smooth_binned(centres, vals, 6000, window=301, log=True)
    np.testing.assert_allclose(lg[300:5850], truth[300:5850], rtol=0.02)
    with pytest.raises(ValueError, match="same shape"):
        smooth_binned(centres, vals[:-1], 6000)


def test_numpy_fallback_when_pyfftw_cannot_load():
    """With pyfftw unimportable the backend is numpy, with one warning, and results agree."""
    import subprocess
    import sys

    code = (
        "import sys, warnings; sys.modules['pyfftw'] = None\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    from ksztri_infer.flatsky import fft, FlatSkyGeometry\n"
        "import numpy as np\n"
        "g = FlatSkyGeometry((32, 40), 1.0); x = np.random.default_rng(0).standard_normal(g.shape)\n"
        "h = g.map2harm(x)\n"
        "assert np.allclose(g.harm2map(h), x)\n"
        "assert np.allclose(h, np.fft.rfft2(x) * g.pixel_area)\n"
        "msgs = [str(m.message) for m in w if 'pyfftw' in str(m.message)]\n"
        "print(fft.backend_name(), len(msgs))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["numpy", "1"]
