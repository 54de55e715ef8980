"""Shipped CAMB spectra, Gaussian fields and the lensed CMB against CAMB's lensed spectrum."""

import numpy as np
import pytest

from ksztri_infer.flatsky import Binner, FlatSkyGeometry, spectrum_to_grid
from ksztri_infer.sky import cmb_spectra, gaussian_harm, lens_map, stream


def test_spectra_shipped_and_physical():
    s = cmb_spectra()
    assert s.lmax == 20000
    for k in ("tt_unlensed", "tt_lensed", "tt_grad", "pp"):
        assert s[k].shape == (20001,) and np.all(np.isfinite(s[k])) and np.all(s[k] >= 0)
    ell = np.arange(s.lmax + 1)
    d = ell * (ell + 1) * s.tt_lensed / (2 * np.pi)
    # first acoustic peak of Planck-2018 LCDM: l ≈ 220, D ≈ 5700-5800 uK^2
    peak = 100 + np.argmax(d[100:400])
    assert 200 <= peak <= 235 and 5500 < d[peak] < 6000
    # lensing smooths the peaks and adds damping-tail power; gradient spectrum in between
    assert s.tt_lensed[3500] > 1.05 * s.tt_unlensed[3500]
    assert s.tt_unlensed[3500] < s.tt_grad[3500] < s.tt_lensed[3500]
    # lensing-potential: L^4 C_L^pp / 2pi ~ 1e-7 near its peak L ~ 40
    dpp = (ell * (ell + 1.0)) ** 2 * s.pp / (2 * np.pi)
    assert 0.7e-7 < dpp[20:100].max() < 1.6e-7
    with pytest.raises(KeyError):
        s["te"]


def test_spectra_file_has_no_pickles():
    from importlib import resources

    p = resources.files("ksztri_infer.sky").joinpath("data", "cmb_spectra_planck2018.npz")
    with resources.as_file(p) as f, np.load(f, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_gaussian_field_reproduces_spectrum():
    """Physical normalisation: binned power of sims equals the binned input to < 2%."""
    g = FlatSkyGeometry((256, 384), (0.8, 1.1))
    ell = np.arange(12001.0)
    cl = 1e-3 * (1 + (ell / 800.0) ** 2) ** -1.3
    edges = np.linspace(200, 8000, 14)
    b = Binner(g, edges)
    ref = b.bin(spectrum_to_grid(cl, g.lmap))
    est = np.mean([b.spectrum(gaussian_harm(g, cl, stream(i, "t"))) for i in range(30)], axis=0)
    assert np.max(np.abs(est / ref - 1)) < 0.02
    # and the map-space variance is the integral of the spectrum
    m = g.harm2map(gaussian_harm(g, cl, stream(99, "t")))
    var_th = g.integrate(spectrum_to_grid(cl, g.lmap) * (g.lmap > 0))
    assert abs(m.var() / var_th - 1) < 0.05


def test_upsampling_is_exact_fourier_interpolation():
    g = FlatSkyGeometry((64, 48), 1.0)
    cl = np.exp(-np.arange(20000.0) / 2000.0)
    h = gaussian_harm(g, cl, stream(1, "x"))
    h[g.shape[0] // 2, :] = 0
    h[:, -1] = 0  # Nyquist row/column are dropped by the padding
    fine_geom = FlatSkyGeometry((128, 96), 0.5)  # the same patch, pixels twice finer
    fine = np.fft.irfft2(g.transfer_harm(h, fine_geom), s=(128, 96)) * 4
    coarse = g.harm2map(h) * g.pixel_area
    np.testing.assert_allclose(fine[::2, ::2] / g.pixel_area, coarse / g.pixel_area,
                               rtol=0, atol=1e-12 * np.abs(coarse).max() / g.pixel_area)


@pytest.fixture(scope="module")
def lensed_sims():
    s = cmb_spectra()
    g = FlatSkyGeometry((512, 512), 1.0)
    edges = np.arange(200, 4401, 400)
    b = Binner(g, edges)
    rl, ru = [], []
    for i in range(24):
        th = gaussian_harm(g, s.tt_unlensed, stream(i, "cmb", "unlensed"))
        ph = gaussian_harm(g, s.pp, stream(i, "cmb", "phi"))
        tl = g.map2harm(lens_map(g, th, ph, upsample=2, order=3))
        rl.append(b.spectrum(tl))
        ru.append(b.spectrum(th))
    bl = b.bin(spectrum_to_grid(s.tt_lensed, g.lmap))
    bu = b.bin(spectrum_to_grid(s.tt_unlensed, g.lmap))
    return b, np.array(rl), np.array(ru), bl, bu


def test_lensed_cmb_matches_camb(lensed_sims):
    """Remapping reproduces CAMB's lensed C_l (an independent, correlation-function route).

    The lensed/unlensed ratio measured on the same unlensed realisations cancels most of
    the cosmic variance; it must match CAMB's ratio to 2% for l < 4000 (measured ~0.5%).
    The plain average must match CAMB within 2% or its MC error (3 sigma).
    """
    b, rl, ru, bl, bu = lensed_sims
    sel = b.centers < 4000
    ratio = (rl / ru).mean(0) / (bl / bu)
    assert np.max(np.abs(ratio[sel] - 1)) < 0.02
    direct = rl.mean(0) / bl
    err = rl.std(0) / np.sqrt(len(rl)) / bl
    assert np.all(np.abs(direct[sel] - 1) < np.maximum(0.02, 3 * err[sel]))


def test_lensing_is_detected(lensed_sims):
    """The test above could fail: unlensed power differs from lensed by > 5% at 3000-4000."""
    b, rl, ru, bl, bu = lensed_sims
    sel = (b.centers > 3000) & (b.centers < 4400)
    assert np.all(np.abs(ru.mean(0)[sel] / bl[sel] - 1) > 0.05)
    assert np.all(np.abs((rl / ru).mean(0)[sel] - 1) > 0.05)


def test_lens_map_small_deflection_is_gradient_term():
    """For a small φ, T(x + ∇φ) − T̃ = ∇φ·∇T̃ to first order (sign and units of α)."""
    g = FlatSkyGeometry((128, 128), 1.0)
    s = cmb_spectra()
    th = gaussian_harm(g, s.tt_unlensed, stream(3, "u"))
    th[g.shape[0] // 2, :] = 0
    th[:, -1] = 0
    ph = gaussian_harm(g, s.pp, stream(3, "p")) * 0.05  # rms deflection ≈ 0.13′
    zero = np.zeros(g.hshape, complex)
    np.testing.assert_allclose(lens_map(g, th, zero), g.harm2map(th), atol=1e-8)
    diff = lens_map(g, th, ph, upsample=2, order=5) - g.harm2map(th)
    grad = (g.harm2map(1j * g.lymap * ph) * g.harm2map(1j * g.lymap * th)
            + g.harm2map(1j * g.lxmap * ph) * g.harm2map(1j * g.lxmap * th))
    rel = np.std(diff - grad) / np.std(grad)
    assert rel < 0.05
    assert np.std(diff + grad) / np.std(grad) > 1.5  # the opposite sign is clearly wrong
    with pytest.raises(ValueError, match="order"):
        lens_map(g, th, zero, order=2)


@pytest.mark.slow
def test_shipped_spectra_reproduced_by_the_script():
    """scripts/make_cmb_spectra.py (CAMB) regenerates the shipped table (low lmax, fast)."""
    pytest.importorskip("camb")
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "make_cmb_spectra.py"
    spec = importlib.util.spec_from_file_location("make_cmb_spectra", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    new = mod.compute(2000, lens_accuracy=1)
    ref = cmb_spectra()
    sl = slice(30, 1500)
    for key, tol in (("tt_unlensed", 1e-3), ("tt_lensed", 2e-3), ("tt_grad", 2e-3),
                     ("pp", 0.03)):
        assert np.max(np.abs(new[key][sl] / ref[key][sl] - 1)) < tol, key
