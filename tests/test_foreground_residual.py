"""Residual foreground maps: the component decomposition is exact and equals the
difference of the cleaned full sky and the same-seed sky without foregrounds, both
through the full sky's ILC weights (docs/foregrounds.md, "The residual map")."""

import numpy as np
import pytest

from ksztri_infer.biases.fg_residual import FOREGROUNDS, ResidualBuilder
from ksztri_infer.preprocess import ArraySplitMaps, compute_ilc, subtract_sources
from ksztri_infer.sky import SkySimulator

SKY = {"geometry": {"shape": [160, 160], "res_arcmin": 1.2}, "lmax": 8000,
       "mask": {"apod_arcmin": 25.0}}
SRC = {"filter": {"lmax": 8000}}
VARIANTS = ["mv", "tsz_cib_nulled"]


@pytest.fixture(scope="module")
def sim():
    return SkySimulator(SKY)


@pytest.fixture(scope="module")
def residuals(sim):
    return ResidualBuilder(sim, SRC, {}, VARIANTS)(5)


def test_total_is_cleaned_full_sky_minus_sky_without_foregrounds(sim, residuals):
    mask = sim.mask()
    r = sim.draw(5)
    splits = ArraySplitMaps.from_realization(r, mask)
    res, cleaned = subtract_sources(splits, SRC)  # detections anywhere (the default)
    assert sum(res.summary["n_point_sources"].values()) > 0  # the subtraction is exercised
    freqs = {c.name: c.freq_ghz for c in r.channels}
    fwhm = {c.name: c.fwhm_arcmin for c in r.channels}
    ilc = compute_ilc(ArraySplitMaps(splits.geometry, cleaned, freqs, fwhm, mask),
                      {"variants": VARIANTS}, keep_maps=True)
    r0 = sim.draw(5, components={c: False for c in FOREGROUNDS})
    for k in (0, 3):  # every split: the noise and CMB cancel exactly
        ilc0 = ilc.split_maps(ArraySplitMaps.from_realization(r0, mask), k)
        for v in VARIANTS:
            direct = ilc.maps[v][k] - ilc0[v]
            assert np.max(np.abs(direct - residuals.maps["total"][v])) < 1e-9 * np.max(np.abs(direct))
    np.testing.assert_allclose(residuals.cl_tot["mv"], ilc.spectra["cl_tot_mv"])


def test_components_add_up_and_nulled_leg_removes_tsz(residuals):
    parts = [c for c in residuals.maps if c != "total"]
    for v in VARIANTS:
        s = sum(residuals.maps[c][v] for c in parts)
        np.testing.assert_allclose(s, residuals.maps["total"][v], atol=1e-10)
    # tSZ is deprojected in the nulled leg (up to the subtracted cluster models, also tSZ SED)
    assert np.std(residuals.maps["tsz"]["tsz_cib_nulled"]) < 0.05 * np.std(residuals.maps["tsz"]["mv"])


def test_same_seed_same_residual(sim, residuals):
    again = ResidualBuilder(sim, SRC, {}, VARIANTS)(5)
    for c in residuals.maps:
        for v in VARIANTS:
            np.testing.assert_array_equal(again.maps[c][v], residuals.maps[c][v])


def test_holes_refused(sim):
    with pytest.raises(ValueError, match="holes"):
        ResidualBuilder(sim, {"holes": {"enabled": True}}, {}, VARIANTS)
