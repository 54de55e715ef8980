"""Inpainting (power unbiased), the MMF cluster finder (Y recovery) and the `ksztri sources`
command (outputs, atomicity, bad inputs)."""

import json

import numpy as np
import pytest

from ksztri_infer.cli import main
from ksztri_infer.flatsky import ARCMIN, Binner, FlatSkyGeometry, gaussian_harm, read_map, write_map
from ksztri_infer.preprocess.clusters import find_clusters
from ksztri_infer.preprocess.inpaint import hole_weight, inpaint_map
from ksztri_infer.preprocess.sources import FilterSettings, beam_grid
from ksztri_infer.sky import T_CMB, cmb_spectra, paint_y, tsz_sed
from ksztri_infer.sky.tsz import ClusterCatalog

CL = np.asarray(cmb_spectra().tt_lensed)


def _noise(g, rng, w):
    return g.map2harm(rng.standard_normal(g.shape)) * (w * ARCMIN) / np.sqrt(g.pixel_area)


def test_inpainting_keeps_power_unbiased_and_zero_fill_does_not():
    g = FlatSkyGeometry((256, 256), 0.5)
    rng = np.random.default_rng(7)
    beam = beam_grid(g, 1.5)
    b = Binner(g, np.array([500.0, 3000.0, 6000.0, 10000.0]))
    ratio, zero = [], []
    for _ in range(8):
        h = gaussian_harm(g, CL, rng) * beam + _noise(g, rng, 16.0)
        m = g.harm2map(h)
        iy, ix = rng.uniform(20, 236, 12), rng.uniform(20, 236, 12)  # ~3% of the area
        out = inpaint_map(g, m, iy, ix, 3.0, 4.0, rng)
        w = hole_weight(g, iy, ix, 3.0, 1.0)
        assert np.all(out[w == 1] == m[w == 1])  # untouched outside the holes
        p0 = b.spectrum(h)
        ratio.append(b.spectrum(g.map2harm(out)) / p0)
        zero.append(b.spectrum(g.map2harm(w * m)) / p0)
    ratio, zero = np.mean(ratio, 0), np.mean(zero, 0)
    print("inpainted / original", ratio, "apodized zero-fill / original", zero)
    np.testing.assert_allclose(ratio, 1.0, atol=0.01)
    assert np.max(np.abs(zero - 1)) > 0.02  # the test can tell a bad fill


@pytest.fixture(scope="module")
def cluster_sky():
    g = FlatSkyGeometry((384, 384), 0.5)
    rng = np.random.default_rng(11)
    chans = [(97.0, 2.2, 12.4), (149.0, 1.5, 16.3)]
    gy, gx = np.meshgrid(np.arange(4) * 96 + 40, np.arange(4) * 96 + 40, indexing="ij")
    iy, ix = gy.ravel(), gx.ravel()
    theta = np.full(iy.size, 2.0)
    y_int = np.exp(rng.uniform(np.log(1.5e-4), np.log(4e-4), iy.size))  # arcmin²
    cat = ClusterCatalog((iy + 0.5) * 0.5, (ix + 0.5) * 0.5, iy * g.shape[1] + ix, y_int, theta)
    yh = paint_y(g, cat, bin_width=0.05)
    cmb = gaussian_harm(g, CL, rng)
    harms = [(cmb + yh * T_CMB * 1e6 * tsz_sed(nu)) * beam_grid(g, fw) + _noise(g, rng, w)
             for nu, fw, w in chans]
    return g, chans, iy, ix, y_int, harms


def test_cluster_finder_recovers_injected_y(cluster_sky):
    g, chans, iy, ix, y_int, harms = cluster_sky
    det, snr, filters = find_clusters(g, harms, [c[0] for c in chans], [c[1] for c in chans],
                                      [2.0], FilterSettings(), threshold=5.0)
    ny, nx = g.shape
    pulls, found = [], 0
    for y, x, yt in zip(iy, ix, y_int):
        d = np.hypot(np.mod(det.iy - y + ny / 2, ny) - ny / 2, np.mod(det.ix - x + nx / 2, nx) - nx / 2)
        if d.size and d.min() < 3:
            k = np.argmin(d)
            found += 1
            pulls.append((det.amp[k] / ARCMIN**2 - yt) / (det.err[k] / ARCMIN**2))
    pulls = np.array(pulls)
    print(f"clusters found {found}/{iy.size}, detections {len(det)}, pull mean {pulls.mean():.2f} "
          f"std {pulls.std():.2f}, S/N {np.round(np.sort(det.snr), 1)}")
    # completeness: the injected Y's span expected S/N ≈ 5–14 (Y over the filter's noise),
    # so clusters near the threshold are found with probability Φ(S/N − 5); every one
    # well above it must be, and the count must match the expected completeness
    from scipy.stats import norm

    expect_snr = y_int / (np.median(det.err) / ARCMIN**2)
    p = norm.cdf(expect_snr - 5.0)
    hit = np.array([np.hypot(np.mod(det.iy - y + ny / 2, ny) - ny / 2,
                             np.mod(det.ix - x + nx / 2, nx) - nx / 2).min() < 3 for y, x in zip(iy, ix)])
    assert np.all(hit[expect_snr > 7.5]), expect_snr[~hit]
    assert abs(found - p.sum()) < 3 * np.sqrt(np.sum(p * (1 - p))) + 0.5, (found, p.sum())
    assert len(det) <= found + 1
    assert abs(pulls.mean()) < 3 / np.sqrt(found) + 0.3
    assert np.all(np.abs(pulls) < 4)
    # the size family picks a size near the injected one for these S/N
    det2, _, _ = find_clusters(g, harms, [c[0] for c in chans], [c[1] for c in chans],
                               [0.5, 1.0, 2.0, 4.0, 8.0], FilterSettings(), threshold=5.0)
    assert np.median(det2.extra["theta500"]) == 2.0


def _sim(tmp_path, name="sky"):
    cfg = tmp_path / "sim.yaml"
    cfg.write_text("geometry: {shape: [192, 192], res_arcmin: 0.5}\nlmax: 20000\n"
                   "instrument: {channels: [f090, f150], n_splits: 2}\n"
                   "components: {cmb: {upsample: 1}}\nmask: {apod_arcmin: 5.0}\n")
    out = tmp_path / name
    assert main(["simulate", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    return out


def test_sources_command_end_to_end(tmp_path):
    sky = _sim(tmp_path)
    cfg = tmp_path / "src.yaml"
    cfg.write_text("holes: {enabled: true, flux_mjy: 10.0, radius_arcmin: 2.0}\n"
                   "clusters: {theta500_arcmin: [1.0, 2.0, 4.0]}\n")
    out = tmp_path / "out"
    assert main(["sources", "--config", str(cfg), "--maps", str(sky), "--out", str(out), "--plots"]) == 0
    from astropy.table import Table

    t = Table.read(out / "point_sources.fits")
    assert str(t["flux"].unit) == "mJy" and set(t["channel"]) <= {"f090", "f150"}
    c = Table.read(out / "clusters.fits")
    assert str(c["Y"].unit) == "arcmin2"
    for ch in ("f090", "f150"):
        for k in range(2):
            g, m = read_map(out / "maps" / f"{ch}_split{k}.fits")
            g0, m0 = read_map(sky / "maps" / f"{ch}_split{k}.fits")
            assert g.shape == g0.shape and np.all(np.isfinite(m))
    summary = json.loads((out / "sources_summary.json").read_text())
    assert summary["n_point_sources"]["f150"] == int(np.sum(t["channel"] == "f150"))
    assert (out / "sources_snr.png").stat().st_size > 1000
    assert (out / "holes.fits").is_file()
    # the mask travels with the cleaned maps, so `ksztri ilc --maps OUT` masks the splits
    np.testing.assert_array_equal(read_map(out / "mask.fits")[1], read_map(sky / "mask.fits")[1])


def test_sources_command_bad_inputs(tmp_path, capsys):
    sky = _sim(tmp_path)
    out = tmp_path / "bad"
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("sources: {snr_minimum: 4}\n")
    assert main(["sources", "--config", str(cfg), "--maps", str(sky), "--out", str(out)]) == 2
    assert "sources.snr_minimum" in capsys.readouterr().err
    assert not out.exists()
    # a missing split
    (sky / "maps" / "f090_split0.fits").rename(tmp_path / "moved.fits")
    assert main(["sources", "--maps", str(sky), "--out", str(out)]) == 2
    assert "missing split" in capsys.readouterr().err and not out.exists()
    (tmp_path / "moved.fits").rename(sky / "maps" / "f090_split0.fits")
    # a channel with a different geometry
    g = FlatSkyGeometry((96, 96), 1.0)
    for k in range(2):
        write_map(sky / "maps" / f"f220_split{k}.fits", np.zeros(g.shape), g,
                  header_cards={"FREQ": 220.0, "FWHM": 1.0})
    assert main(["sources", "--maps", str(sky), "--out", str(out)]) == 2
    assert "geometry" in capsys.readouterr().err and not out.exists()
    assert not list(tmp_path.glob(".bad.*"))  # no temporary folder left behind
    # no maps at all
    assert main(["sources", "--maps", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "--maps" in capsys.readouterr().err and not out.exists()
