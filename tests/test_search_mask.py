"""The mask ``ksztri sources`` writes is zero where no source was searched for
(``docs/preprocess.md``, "The mask the sources step writes"; :mod:`ksztri_infer.preprocess.search_mask`).

Independent routes: the taper against the great-circle distance to the nearest unsearched
pixel centre computed by brute force (haversine over every such pixel); on CAR maps a bright
source in the outer taper of an apodized mask (W < ``mask_min``: not searched) ends up
outside the written mask, while the mask deep inside is the input's.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pixell")

from ksztri_infer.flatsky import FlatSkyGeometry, gaussian_beam
from ksztri_infer.preprocess.search_mask import restricted_mask, searched_taper
from ksztri_infer.preprocess.sphere_filter import pixel_radec
from ksztri_infer.seds import uk_per_jy_sr
from ksztri_infer.sphere import CarGeometry


def _great_circle(dec0, ra0, dec, ra):
    h = np.sin(0.5 * (dec - dec0)) ** 2 + np.cos(dec0) * np.cos(dec) * np.sin(0.5 * (ra - ra0)) ** 2
    return 2 * np.arcsin(np.sqrt(h))


def test_car_taper_is_the_cosine_of_the_brute_force_great_circle_distance():
    geom = CarGeometry.from_footprint(4.0, [-20.0, 20.0], [0.0, 12.0], lmax=600)
    ny, nx = geom.shape
    iy, ix = np.mgrid[:ny, :nx]
    dec, ra = pixel_radec(geom, iy, ix)
    searched = (dec < np.deg2rad(12.0)) & (ra > np.deg2rad(2.0)) & (ra < np.deg2rad(10.0))
    r_arcmin = 90.0
    taper = searched_taper(geom, searched, r_arcmin)
    assert np.all(taper[~searched] == 0.0)
    rng = np.random.default_rng(4)
    picks = rng.choice(np.flatnonzero(searched), 60, replace=False)
    out_dec, out_ra = dec[~searched], ra[~searched]
    d = np.array([_great_circle(dec.flat[p], ra.flat[p], out_dec, out_ra).min() for p in picks])
    x = np.clip(d / np.deg2rad(r_arcmin / 60.0), 0, 1)
    np.testing.assert_allclose(taper.flat[picks], 0.5 * (1 - np.cos(np.pi * x)), atol=2e-3)
    assert np.any((taper.flat[picks] > 0.05) & (taper.flat[picks] < 0.95))  # the test sees the ramp


def test_restricted_mask_is_the_mask_times_the_taper_and_none_when_all_searched():
    g = FlatSkyGeometry((64, 64), 1.0)
    mask = np.random.default_rng(0).uniform(0.2, 1.0, g.shape)
    assert restricted_mask(g, mask, None, 10.0) is None
    assert restricted_mask(g, mask, np.ones(g.shape, bool), 10.0) is None
    searched = np.zeros(g.shape, bool)
    searched[10:54, 8:60] = True
    out = restricted_mask(g, mask, searched, 5.0)
    assert np.all(out[~searched] == 0.0)
    np.testing.assert_array_equal(out[20:44, 18:50], mask[20:44, 18:50])  # ≥ 5′ inside: R = 1
    ramp = out[10:15, 30] / mask[10:15, 30]  # d = 1 … 5 pixels of 1′ from the edge row 9
    np.testing.assert_allclose(ramp, 0.5 * (1 - np.cos(np.pi * np.arange(1, 6) / 5.0)), atol=1e-12)
    np.testing.assert_allclose(restricted_mask(g, None, searched, 5.0), out / mask, rtol=1e-14)


def test_a_source_in_the_unsearched_taper_is_outside_the_written_mask(tmp_path):
    from astropy.io import fits

    from ksztri_infer.flatsky import write_map
    from ksztri_infer.maps_backend import output_cards
    from ksztri_infer.preprocess.source_pipeline import run_sources

    fwhm, nu = 8.0, 149.0
    geom = CarGeometry.from_footprint(2.0, [-2.0, 2.0], [0.0, 4.0], lmax=1200)
    ny, nx = geom.shape
    iy, ix = np.mgrid[:ny, :nx]
    edge = np.minimum.reduce([iy + 0.5, ny - iy - 0.5, ix + 0.5, nx - ix - 0.5]) * 2.0  # arcmin
    mask = 0.5 * (1 - np.cos(np.pi * np.clip(edge / 40.0, 0, 1)))  # a 40′ taper
    y_in, x_in, y_edge = ny // 2, nx // 2, 4  # the edge source at 8–10′ from the border: W ≈ 0.2
    assert mask[y_edge, x_in] < 0.3
    delta = np.zeros(geom.shape)
    area = np.asarray(geom.pixel_areas())
    u = float(uk_per_jy_sr(nu))
    for y, s_jy in ((y_in, 0.4), (y_edge, 2.0)):
        delta[y, x_in] = s_jy * u / area[y, x_in]
    sky = np.asarray(geom.harm2map(geom.filter_harm(geom.map2harm(delta), gaussian_beam(fwhm, geom.lmax))))
    rng = np.random.default_rng(5)
    cards, wcs = output_cards(geom)
    (tmp_path / "in" / "maps").mkdir(parents=True)
    for k in range(2):
        m = sky + rng.standard_normal(geom.shape) * np.sqrt(2e-4 / area)
        write_map(tmp_path / "in" / "maps" / f"f150_split{k}.fits", m, geom,
                  header_cards={**cards, "FREQ": nu, "FWHM": fwhm}, wcs=wcs)
    write_map(tmp_path / "in" / "mask.fits", mask, geom, header_cards=cards, unit="", wcs=wcs)
    cfg = {"filter": {"lmin": 100, "lmax": 1200, "mask_apod_arcmin": 20.0}, "clusters": {"enabled": False},
           "holes": {"enabled": False}}
    summary = run_sources(cfg, tmp_path / "in", tmp_path / "out")
    assert summary["mask_restricted"]["apod_arcmin"] == 20.0
    table = fits.getdata(tmp_path / "out" / "point_sources.fits", 1)
    assert np.any(np.hypot(table["y_pix"] - y_in, table["x_pix"] - x_in) < 1)  # found and subtracted
    assert not np.any(np.abs(table["y_pix"] - y_edge) < 3)  # not searched there
    out = fits.getdata(tmp_path / "out" / "mask.fits").astype(float)
    assert fits.getheader(tmp_path / "out" / "mask.fits")["KSZBACK"] == "car"
    assert out[y_edge, x_in] == 0.0 and np.all(out[mask < 0.5] == 0.0)
    deep = edge > 20.0 + 20.0 + 2.0  # W ≥ 0.5 from 20′; R = 1 from 20′ further in
    np.testing.assert_allclose(out[deep], mask[deep], rtol=1e-6)
