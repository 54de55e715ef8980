"""Noise spectra and maps, hit-count maps, and the instrument presets."""

import numpy as np
import pytest
from astropy import units as u

from ksztri_infer.flatsky import ARCMIN, Binner, FlatSkyGeometry, spectrum_to_grid
from ksztri_infer.sky import (
    PRESETS,
    get_instrument,
    hit_map,
    noise_map,
    noise_spectrum,
    preset_names,
    stream,
)
from ksztri_infer.sky.seds import T_CMB

G = FlatSkyGeometry((256, 256), 0.5)


@pytest.mark.parametrize("lknee,alpha", [(0.0, 0.0), (2000.0, -3.5)])
def test_noise_power_matches_input(lknee, alpha):
    nl = noise_spectrum(30000, 16.3 * 2, lknee, alpha)
    edges = np.linspace(500, 20000, 12)
    b = Binner(G, edges)
    est = np.mean([b.spectrum(G.map2harm(noise_map(G, nl, stream(i, "n"))))
                   for i in range(40)], axis=0)
    ref = b.bin(spectrum_to_grid(nl, G.lmap))
    assert np.max(np.abs(est / ref - 1)) < 0.02
    if lknee == 0:
        # white: pixel variance = w² / Δ², w in μK·rad
        m = noise_map(G, nl, stream(0, "n"))
        assert m.std() == pytest.approx(32.6 * ARCMIN / np.sqrt(G.pixel_area), rel=0.01)
    else:
        assert ref[0] > 3 * ref[-1]  # the 1/f term is really there


def test_noise_spectrum_validation():
    with pytest.raises(ValueError, match="white_uk_arcmin"):
        noise_spectrum(100, -1.0)
    with pytest.raises(ValueError, match="alpha"):
        noise_spectrum(100, 1.0, 1000.0, 2.0)


def test_inhomogeneous_noise_follows_hits():
    g = FlatSkyGeometry((512, 512), 1.0)
    hits = hit_map(g, stream(0, "hits"), scatter=0.5, ell_scale=60.0)
    assert np.all(hits > 0) and np.mean(1 / hits) == pytest.approx(1.0, rel=1e-12)
    assert 0.3 < np.std(np.log(hits)) < 0.7
    nl = noise_spectrum(20000, 20.0)
    m = noise_map(g, nl, stream(1, "n"), hits=hits)
    # local variance ∝ 1/h: compare 16×16-pixel block variances with block mean of 1/h
    blk = lambda a: a.reshape(32, 16, 32, 16).mean(axis=(1, 3))  # noqa: E731
    var = blk(m**2)
    pred = blk(1 / hits) * (20.0 * ARCMIN) ** 2 / g.pixel_area
    slope = np.polyfit(pred.ravel(), var.ravel(), 1)[0]
    assert 0.9 < slope < 1.1
    # the patch-averaged power is still N_l
    b = Binner(g, np.linspace(2000, 9000, 5))
    assert np.allclose(b.spectrum(g.map2harm(m)) / b.bin(spectrum_to_grid(nl, g.lmap)), 1,
                       atol=0.04)


def test_presets_complete_and_sane():
    assert set(preset_names()) >= {"act_dr6_like", "so_baseline", "so_goal", "s4_wide",
                                   "spt3g_like"}
    for name in preset_names():
        inst = get_instrument(name)
        assert inst.n_splits >= 1 and len(inst.channels) >= 3
        for c in inst.channels:
            assert 10 < c.freq_ghz < 1000 and 0.5 < c.fwhm_arcmin < 15
            assert c.noise_uk_arcmin > 0
    act = get_instrument("act_dr6_like")
    f090, f150 = act.channel("f090"), act.channel("f150")
    assert (f090.freq_ghz, f090.fwhm_arcmin, f090.noise_uk_arcmin) == (97.0, 2.2, 12.4)
    assert (f150.freq_ghz, f150.fwhm_arcmin, f150.noise_uk_arcmin) == (149.0, 1.5, 16.3)
    assert act.n_splits == 4 and act.fourier_mask == (90.0, 50.0)
    # 4 independent splits: each split has twice the coadd noise
    assert f090.split_noise_uk_arcmin(4) == pytest.approx(24.8)
    for n in ("p217", "p353", "p545"):
        c = act.channel(n)
        assert c.shared_splits and c.split_noise_uk_arcmin(4) == c.noise_uk_arcmin
    # the goal is deeper than the baseline in every SO channel
    for cb, cg in zip(PRESETS["so_baseline"].channels, PRESETS["so_goal"].channels, strict=True):
        assert cg.noise_uk_arcmin < cb.noise_uk_arcmin and cg.freq_ghz == cb.freq_ghz


def test_planck_545_noise_conversion_matches_astropy():
    """545 GHz noise given in kJy/sr·deg, converted to μK_CMB·arcmin via dB/dT."""
    c = get_instrument("act_dr6_like").channel("p545")
    jy = 0.78e3 * 60  # Jy/sr·arcmin
    ref = (jy * u.Jy / u.sr).to(u.uK, equivalencies=u.thermodynamic_temperature(
        545 * u.GHz, T_cmb=T_CMB * u.K)).value
    assert c.noise_uk_arcmin == pytest.approx(ref, rel=1e-6)
    assert 700 < c.noise_uk_arcmin < 900


def test_presets_are_copies():
    a = get_instrument("so_goal")
    b = a.with_overrides({"f093": {"noise_uk_arcmin": 1.0}})
    assert b.channel("f093").noise_uk_arcmin == 1.0
    assert get_instrument("so_goal").channel("f093").noise_uk_arcmin == 5.8
    with pytest.raises(ValueError, match="noise_uk_arcmin"):
        a.with_overrides({"f093": {"noise_uk_arcmin": -1.0}})
    with pytest.raises(ValueError, match="unknown instrument preset"):
        get_instrument("planck_only")
