"""Residual foreground maps: the component decomposition is exact and equals the
difference of the cleaned, inpainted full sky and the same-seed sky without foregrounds
inpainted by the same operators and draws, both through the full sky's ILC weights
(docs/foregrounds.md, "The residual map", "Holes")."""

import numpy as np
import pytest

from ksztri_infer.foregrounds.residuals import FOREGROUNDS, ResidualBuilder
from ksztri_infer.preprocess import ArraySplitMaps, compute_ilc, subtract_sources
from ksztri_infer.preprocess.inpaint import ConstrainedInpainter, _power2d, fill_mean_and_differences
from ksztri_infer.seeding import stream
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


def _inpainted_like(res, splits, other):
    """``other``'s splits inpainted with the operators and draws that filled ``splits`` (the
    sources run ``res``), as ``inpaint_splits`` draws them (docs/foregrounds.md, "Holes"):
    each channel's split-mean inpainter and, for each split's difference from the mean,
    the inpainter of the *filled* sky's difference (the two skies' differences are the same
    noise, equal up to rounding, but a rebuilt inpainter's root can rotate within
    degenerate eigenspaces and draw differently)."""
    h, (hy, hx), g = res.cfg.holes, res.holes, splits.geometry
    out = {}
    for c in res.channels:
        pre, inp = res.cleaned_and_inpainter(splits, c)
        if inp is None:  # not a hole channel (Planck): subtracted only
            out[c] = [other.read(c, k) for k in range(other.n_splits)]
            continue
        pre = [s - g.harm2map(res.models[c]) for s in (splits.read(c, k) for k in range(splits.n_splits))]
        sp = [other.read(c, k) for k in range(other.n_splits)]
        rng = stream(h.seed, "inpaint", c)
        mean, mean_pre = np.mean(sp, axis=0), np.mean(pre, axis=0)
        mean_f = inp.fill(mean, hy, hx, rng)
        d_inps = iter([ConstrainedInpainter(g, _power2d(g, p - mean_pre, res.cfg.filter.smooth_window),
                                            h.radius_arcmin, h.context_arcmin) for p in pre])
        # the filled sky's difference inpainters, in split order
        out[c] = fill_mean_and_differences(sp, mean, mean_f, (hy, hx), rng,
                                           lambda d, d_inps=d_inps: next(d_inps))
    return out


def test_total_is_cleaned_full_sky_minus_sky_without_foregrounds(sim, residuals):
    mask = sim.mask()
    r = sim.draw(5)
    splits = ArraySplitMaps.from_realization(r, mask)
    res, cleaned = subtract_sources(splits, SRC)  # detections anywhere (the default)
    assert sum(res.summary["n_point_sources"].values()) > 0  # the subtraction is exercised
    assert res.summary["n_holes"] > 0 and residuals.info["n_holes"] == res.summary["n_holes"]
    freqs = {c.name: c.freq_ghz for c in r.channels}
    fwhm = {c.name: c.fwhm_arcmin for c in r.channels}
    ilc = compute_ilc(ArraySplitMaps(splits.geometry, cleaned, freqs, fwhm, mask),
                      {"variants": VARIANTS}, keep_maps=True)
    r0 = sim.draw(5, components={c: False for c in FOREGROUNDS})
    # the sky without foregrounds, inpainted by the same operators with the same draws
    sky0 = ArraySplitMaps.from_realization(r0, mask)
    sky0 = ArraySplitMaps(splits.geometry, _inpainted_like(res, splits, sky0), freqs, fwhm, mask)
    for k in (0, 3):  # every split: the noise, the CMB and the inpainting draws cancel exactly
        ilc0 = ilc.split_maps(sky0, k)
        for v in VARIANTS:
            direct = ilc.maps[v][k] - ilc0[v]
            assert np.max(np.abs(direct - residuals.maps["total"][v])) < 1e-9 * np.max(np.abs(direct))
    np.testing.assert_allclose(residuals.cl_tot["mv"], ilc.spectra["cl_tot_mv"])


@pytest.fixture(scope="module")
def plain(sim):
    """The same sky with subtraction only (no holes)."""
    return ResidualBuilder(sim, {**SRC, "holes": {"enabled": False}}, {}, VARIANTS)(5)


@pytest.mark.slow  # a second residual of the sky (subtraction only)
def test_nulled_leg_removes_tsz_without_holes(plain):
    # tSZ is deprojected in the nulled leg (up to the subtracted cluster models, also tSZ SED)
    assert np.std(plain.maps["tsz"]["tsz_cib_nulled"]) < 0.05 * np.std(plain.maps["tsz"]["mv"])


def test_nulled_leg_removes_tsz(residuals):
    # with holes, each channel is filled with its own power, so inside a hole the residual
    # no longer follows the tSZ SED exactly: a small leak (7.5 % of the MV tSZ rms here)
    ratio = np.std(residuals.maps["tsz"]["tsz_cib_nulled"]) / np.std(residuals.maps["tsz"]["mv"])
    assert ratio < 0.1


@pytest.mark.slow
def test_holes_change_the_residual(residuals, plain):
    assert "n_holes" in residuals.info and plain.info["n_holes"] == 0
    t, t0 = residuals.maps["total"]["mv"], plain.maps["total"]["mv"]
    assert np.max(np.abs(t - t0)) > 1e-3 * np.max(np.abs(t0))


def test_components_add_up(residuals):
    parts = [c for c in residuals.maps if c != "total"]
    for v in VARIANTS:
        s = sum(residuals.maps[c][v] for c in parts)
        np.testing.assert_allclose(s, residuals.maps["total"][v], atol=1e-10)


def test_same_seed_same_residual(sim, residuals):
    again = ResidualBuilder(sim, SRC, {}, VARIANTS)(5)
    for c in residuals.maps:
        for v in VARIANTS:
            np.testing.assert_array_equal(again.maps[c][v], residuals.maps[c][v])


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """The SKY of these tests, seed 5, through ksztri simulate → sources → ilc on disk."""
    import yaml

    from ksztri_infer.cli import main

    d = tmp_path_factory.mktemp("written")
    (d / "sky.yaml").write_text(yaml.safe_dump(SKY))
    (d / "src.yaml").write_text(yaml.safe_dump(SRC))
    assert main(["simulate", "--config", str(d / "sky.yaml"), "--out", str(d / "sky"), "--seed", "5",
                 "--quiet"]) == 0
    assert main(["sources", "--config", str(d / "src.yaml"), "--maps", str(d / "sky"),
                 "--out", str(d / "sources")]) == 0
    assert main(["ilc", "--maps", str(d / "sources"), "--out", str(d / "ilc"), "--quiet"]) == 0
    return d


def test_written_catalogues_rebuild_the_subtracted_models(written):
    from ksztri_infer.flatsky import read_map
    from ksztri_infer.preprocess.source_output import read_sources

    s = read_sources(written / "sources")
    assert sum(len(d) for d in s.point_sources.values()) > 0
    g, _ = read_map(written / "sky" / "maps" / "f090_split0.fits")
    _, keep = read_map(written / "sources" / "holes.fits")  # outside the inpainted holes
    assert s.summary["n_holes"] > 0 and np.mean(keep < 1) < 0.5
    # (a hole at the border is filled periodically: its far side wraps over the opposite edge)
    e = int(np.ceil(s.cfg.holes.radius_arcmin / 1.2)) + 1
    keep[:e], keep[-e:], keep[:, :e], keep[:, -e:] = 0, 0, 0, 0
    models = s.models_harm(g)
    for c in s.specs:
        _, sky = read_map(written / "sky" / "maps" / f"{c}_split2.fits")
        _, cleaned = read_map(written / "sources" / "maps" / f"{c}_split2.fits")
        m = g.harm2map(models[c])
        d = (sky - cleaned - m)[keep == 1]
        assert np.max(np.abs(d)) < 1e-9 * max(1.0, np.max(np.abs(m))), c


def test_ilc_filters_equal_split_maps(written):
    from ksztri_infer.preprocess.ilc_maps import load_ilc
    from ksztri_infer.preprocess.splitmaps import find_split_maps

    ilc = load_ilc(written / "ilc", written / "sources", VARIANTS)
    maps = find_split_maps(written / "sources")
    direct = ilc.split_maps(maps, 1)
    via = ilc.combine_maps({c: maps.read(c, 1) for c in maps.channels})
    for v in VARIANTS:
        np.testing.assert_allclose(via[v], direct[v], rtol=0, atol=1e-10 * np.max(np.abs(direct[v])))


def test_written_sky_equals_in_memory_residual(written, sim, residuals):
    # the written sky's own models and ILC give the residual the in-memory pipeline gives
    # (up to the float32 FITS maps the written run detected sources in)
    from ksztri_infer.foregrounds.residuals import WrittenSky

    w = WrittenSky(written / "sky", written / "sources", written / "ilc", VARIANTS)
    res = w.residuals()
    assert res.seed == 5 and res.info["n_point_sources"] == residuals.info["n_point_sources"]
    for c in residuals.maps:
        for v in VARIANTS:
            a, b = res.maps[c][v], residuals.maps[c][v]
            assert np.max(np.abs(a - b)) <= 1e-5 * max(np.max(np.abs(b)), 1e-3 * np.max(
                np.abs(residuals.maps["total"][v]))), (c, v)
    np.testing.assert_allclose(res.cl_tot["mv"][100:], residuals.cl_tot["mv"][100:], rtol=1e-6)
