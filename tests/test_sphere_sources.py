"""``ksztri sources`` on CAR maps (docs/sphere.md, "Sources on the sphere").

Independent routes: the matched filter's σ and unit response against the flat-sky
Gaussian integrals (white noise, Gaussian beam); injected sources at sub-pixel RA/Dec
made by ducc0's exact adjoint synthesis at arbitrary points (not by the package's
painting) found at their positions with their fluxes; hole areas against the cap area
2π(1 − cos r) and its apodized integral; the per-ℓ binned power against the general
binner; output headers with KSZBACK; slow: simulate → sources → ilc on a CAR sky.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

pytest.importorskip("pixell")

from ksztri_infer.flatsky import ARCMIN, gaussian_beam
from ksztri_infer.preprocess.noise_power import binned_power
from ksztri_infer.preprocess.sphere_filter import (
    SphereFilter,
    binned_power_alm,
    paint_profiles,
    pixel_radec,
    radec_pixel,
    refine_peaks,
)
from ksztri_infer.preprocess.sphere_sources import cap_weight
from ksztri_infer.seds import uk_per_jy_sr
from ksztri_infer.sphere import CarGeometry

FWHM, NU = 8.0, 149.0  # 4 pixels per FWHM and B(lmax) = 0.01: the kernels barely ring


def _geometry(lmax=3000):
    return CarGeometry.from_footprint(2.0, [-2.0, 2.0], [0.0, 4.0], lmax=lmax)


def _point_alms(geom, dec, ra, weights):
    """Σ_i w_i Y*_ℓm(n̂_i) at arbitrary points, exactly: per point, ducc0's adjoint synthesis
    of a delta in the first pixel of one ring at θ_i with φ₀ = RA_i (healpy order)."""
    import ducc0

    nphi = 2 * geom.lmax + 2
    out = np.zeros(geom.hshape, complex)
    for d, r, w in zip(dec, ra, weights):  # test code: one ring per point
        ring = np.zeros((1, nphi))
        ring[0, 0] = w
        out += ducc0.sht.experimental.adjoint_synthesis(
            map=ring, theta=np.array([0.5 * np.pi - d]), nphi=np.array([nphi], np.uint64),
            phi0=np.array([float(r)]), ringstart=np.array([0], np.uint64), spin=0, lmax=geom.lmax,
            nthreads=1)[0]
    return out


def _sources(geom, n=6, seed=3):
    """n positions well inside the footprint, off the pixel centres."""
    rng = np.random.default_rng(seed)
    ny, nx = geom.shape
    y = rng.uniform(0.25 * ny, 0.75 * ny, n) + 0.37
    x = np.linspace(0.2 * nx, 0.8 * nx, n) + rng.uniform(-0.5, 0.5, n)
    return pixel_radec(geom, y, x), (y, x)


def test_filter_sigma_and_response_match_the_flat_gaussian_integrals():
    lmax, fwhm, w, u = 6000, 10.0, 2e-5, 1.0
    sig = fwhm * ARCMIN / np.sqrt(8 * np.log(2))
    b = gaussian_beam(fwhm, lmax)
    mf = SphereFilter((u * b)[None], np.full((1, 1, lmax + 1), w), np.ones(lmax + 1, bool))
    # ∫ d²l/(2π)² u² B²/w = u²/(4π w σ²) (lmax σ = 7.4: the tail is e^{−55})
    assert mf.sigma == pytest.approx(np.sqrt(4 * np.pi * w) * sig / u, rel=2e-3)
    k = mf.kernel(10 * fwhm * ARCMIN, 0.01 * ARCMIN)
    assert k.values[0] == pytest.approx(1.0, abs=1e-9)
    theta = np.linspace(0, 3 * fwhm, 13) * ARCMIN  # white noise: ψ ∝ B, K = B ∗ B
    np.testing.assert_allclose(k(theta), np.exp(-theta**2 / (4 * sig**2)), atol=2e-3)


def test_noiseless_sources_at_subpixel_positions_are_refined_exactly():
    geom = _geometry()
    (dec, ra), (y, x) = _sources(geom, n=4)
    fwhm = FWHM
    u = float(uk_per_jy_sr(NU))
    flux = np.linspace(0.02, 0.08, dec.size)
    b = gaussian_beam(fwhm, geom.lmax)
    alm = geom.filter_harm(_point_alms(geom, dec, ra, flux * u), b)
    mf = SphereFilter((u * b)[None], np.full((1, 1, geom.lmax + 1), 1e-5), np.ones(geom.lmax + 1, bool))
    fmap = np.asarray(geom.harm2map(mf.filter_harm(geom, [alm])))
    kernel = mf.kernel(10 * fwhm * ARCMIN, 2 * ARCMIN / 64)
    y0, x0, a = refine_peaks(geom, fmap, kernel, np.rint(y).astype(int), np.rint(x).astype(int))
    np.testing.assert_allclose(y0, y, atol=2e-3)
    np.testing.assert_allclose(x0, x, atol=2e-3)
    np.testing.assert_allclose(a, flux, rtol=2e-3)
    # the painted model is the map of the harmonic one (band-limited beam, great-circle θ)
    from ksztri_infer.preprocess.sphere_filter import RadialProfile

    prof = RadialProfile.from_harm(b, 6 * fwhm * ARCMIN, 2 * ARCMIN / 64)
    painted = paint_profiles(geom, dec, ra, flux * u, prof)
    exact = np.asarray(geom.harm2map(alm))
    assert np.max(np.abs(painted - exact)) < 4e-3 * np.max(np.abs(exact))


@pytest.mark.slow
def test_injected_sources_found_at_their_positions_with_their_fluxes():
    from ksztri_infer.preprocess.source_pipeline import find_sources
    from ksztri_infer.preprocess.splitmaps import ArraySplitMaps

    geom = _geometry()
    (dec, ra), (y, x) = _sources(geom, n=8, seed=5)
    u = float(uk_per_jy_sr(NU))
    flux = np.linspace(0.3, 1.0, dec.size)
    b = gaussian_beam(FWHM, geom.lmax)
    sky = np.asarray(geom.harm2map(geom.filter_harm(_point_alms(geom, dec, ra, flux * u), b)))
    rng = np.random.default_rng(11)
    white = 2e-4  # μK² sr per split: 49 μK·arcmin
    area = np.asarray(geom.pixel_areas())
    splits = [sky + rng.standard_normal(geom.shape) * np.sqrt(white / area) for _ in range(2)]
    cfg = {"filter": {"lmin": 20, "local_noise_arcmin": None},  # white noise: no CMB to high-pass
           "clusters": {"enabled": False}, "holes": {"enabled": False}}
    res = find_sources(ArraySplitMaps(geom, {"f150": splits}, {"f150": NU}, {"f150": FWHM}), cfg)
    t = res.tables[0]
    assert len(t) == dec.size  # every source, nothing else
    tdec, tra = np.deg2rad(np.asarray(t["dec"], float)), np.deg2rad(np.asarray(t["ra"], float))
    j = np.argmin(np.abs(tdec[:, None] - dec[None]) + np.abs(tra[:, None] - ra[None]), axis=1)
    yy, xx = radec_pixel(geom, tdec, tra)
    sep = np.hypot(yy - y[j], xx - x[j])
    assert np.max(sep) < 0.25 and np.median(sep) < 0.1  # pixels (S/N 20 … 70)
    z = (np.asarray(t["flux"], float) * 1e-3 - flux[j]) / (np.asarray(t["flux_err"], float) * 1e-3)
    assert np.all(np.abs(z) < 4) and abs(np.mean(z)) < 2
    # the analytic σ of white noise (2 splits averaged) and the flat Gaussian integral
    sig = FWHM * ARCMIN / np.sqrt(8 * np.log(2))
    ell = np.arange(geom.lmax + 1)
    inv = np.sum(((2 * ell + 1) / (4 * np.pi) * (u * b) ** 2 / (white / 2))[ell >= 20])
    assert res.sigma_mjy["f150"] * 1e-3 == pytest.approx(inv**-0.5, rel=0.05)
    assert inv**-0.5 == pytest.approx(np.sqrt(4 * np.pi * white / 2) * sig / u, rel=0.5)
    # subtraction: the cleaned maps hold the noise only (residual ≪ the sources' peaks)
    resid = res.cleaned(ArraySplitMaps(geom, {"f150": splits}, {"f150": NU}, {"f150": FWHM}), "f150")
    left = resid[0] - (splits[0] - sky)  # what is left of the sources
    assert np.sum(left**2) < 1e-2 * np.sum(sky**2)  # flux and position errors: ~3e-3


@pytest.mark.parametrize("apod", [0.0, 5.0])
def test_hole_area_is_the_spherical_cap(apod):
    r = 30.0
    R, A = r * ARCMIN, apod * ARCMIN
    cap = 2 * np.pi * (1 - np.cos(R))
    if apod:
        cap += quad(lambda t: 0.5 * (1 + np.cos(np.pi * (t - R) / A)) * 2 * np.pi * np.sin(t), R, R + A)[0]
    for d in (0.0, 40.0, 70.0):  # at 70° a cap spans 2.9× as many columns as rows
        geom = CarGeometry.from_footprint(1.0, [d - 1.0, d + 1.0], [10.0 - 3.0, 10.0 + 3.0], lmax=10)
        dec, ra = np.deg2rad([d + 0.004]), np.deg2rad([10.01])
        w = cap_weight(geom, dec, ra, r, apod)
        area = float(np.sum(np.asarray(geom.pixel_areas()) * (1 - w)))
        assert area == pytest.approx(cap, rel=5e-3 if apod == 0 else 1e-3), d
        yc, xc = (np.rint(v).astype(int) for v in radec_pixel(geom, dec, ra))
        assert np.all(w[yc, xc] == 0) and w.max() == 1.0


def test_inpainted_caps_draw_the_pixel_variance_of_white_noise():
    from ksztri_infer.preprocess.sources import FilterSettings
    from ksztri_infer.preprocess.sphere_inpaint import CarInpainter, car_inpainter
    from ksztri_infer.preprocess.sphere_sources import car_search

    geom = CarGeometry.from_footprint(3.0, [-2.5, 2.5], [0.0, 5.0])  # alms to N − 1 = 3599
    rng = np.random.default_rng(4)
    ell = np.arange(geom.lmax + 1.0)
    cl = 2e-2 * np.exp(-((ell / 100.0) ** 2))  # a smooth field (34′ ≫ the 9′ caps) ...
    cl[:2] = 0
    smooth = np.asarray(geom.harm2map(geom.gaussian_harm(cl, rng)))
    white = 1e-5 / np.asarray(geom.pixel_areas())  # ... plus white pixel noise of 1e-5 μK² sr
    m = smooth + rng.standard_normal(geom.shape) * np.sqrt(white)
    search = car_search(geom, FilterSettings(), np.ones(geom.shape))
    c = np.arange(15, geom.shape[0] - 14, 15)
    iy, ix = (v.ravel().astype(float) for v in np.meshgrid(c, c, indexing="ij"))
    inp = car_inpainter(search, m, 9.0, 6.0)
    bare = CarInpainter(geom, np.array(search.noise([search.harm(m)])[0, 0]), 0.0, 9.0, 6.0)  # ξ alone

    def draw_variance(p):
        mean = p.fill(m, iy, ix, None)
        hole = mean != m
        d = [(p.fill(m, iy, ix, np.random.default_rng(30 + k)) - mean)[hole] ** 2 / white[hole]
             for k in range(3)]
        return float(np.mean(d)), hole, mean

    v, hole, mean = draw_variance(inp)
    assert hole.sum() > 600 and 0.88 < v < 1.08  # the conditional variance: white noise's w/a_i
    assert draw_variance(bare)[0] < 0.8  # the alms' ξ(0) alone holds ~π/4 of it
    assert np.corrcoef(mean[hole], smooth[hole])[0, 1] > 0.8  # the smooth field is predicted


def test_binned_power_of_alms_is_the_general_binner():
    g = CarGeometry.from_footprint(30.0, [-30, 30], [0, 60], lmax=200)
    rng = np.random.default_rng(1)
    a, b = (g.gaussian_harm(1 / (1 + np.arange(201.0)), rng) for _ in range(2))
    for bw, lmin in [(None, 0.0), (3.0, 7.0)]:
        c1, p1 = binned_power(g, a, b, bw, lmin)
        c2, p2 = binned_power_alm(g, a, b, bw, lmin)
        np.testing.assert_allclose(c2, c1, rtol=0, atol=1e-12)
        np.testing.assert_allclose(p2, p1, rtol=1e-12, atol=1e-15 * np.max(np.abs(p1)))


def _write_car_folder(path, geom, splits, mask=None):
    from ksztri_infer.flatsky import write_map
    from ksztri_infer.maps_backend import output_cards

    cards, wcs = output_cards(geom)
    (path / "maps").mkdir(parents=True)
    for k, m in enumerate(splits):
        write_map(path / "maps" / f"f150_split{k}.fits", m, geom,
                  header_cards={**cards, "FREQ": NU, "FWHM": FWHM}, wcs=wcs)
    if mask is not None:
        write_map(path / "mask.fits", mask, geom, header_cards=cards, unit="", wcs=wcs)


def test_outputs_of_car_inputs_carry_kszback_and_the_car_wcs(tmp_path):
    from astropy.io import fits

    from ksztri_infer.preprocess.map_files import read_map_file
    from ksztri_infer.preprocess.source_pipeline import run_sources

    geom = CarGeometry.from_footprint(2.0, [-1.5, 1.5], [0.0, 3.0], lmax=1200)
    rng = np.random.default_rng(2)
    (dec, ra), _ = _sources(geom, n=2, seed=1)
    u = float(uk_per_jy_sr(NU))
    sky = np.asarray(geom.harm2map(geom.filter_harm(_point_alms(geom, dec, ra, [1.5, 1.2]) * u,
                                                    gaussian_beam(FWHM, geom.lmax))))
    area = np.asarray(geom.pixel_areas())
    splits = [sky + rng.standard_normal(geom.shape) * np.sqrt(2e-4 / area) for _ in range(2)]
    _write_car_folder(tmp_path / "in", geom, splits)
    cfg = {"filter": {"lmin": 100, "lmax": 1200}, "clusters": {"enabled": False},
           "holes": {"radius_arcmin": 4.0, "context_arcmin": 4.0}}
    summary = run_sources(cfg, tmp_path / "in", tmp_path / "out")
    assert summary["backend"] == "car" and summary["n_point_sources"]["f150"] >= 2
    assert summary["n_holes"] >= 2
    for name in ("maps/f150_split0.fits", "maps/f150_split1.fits", "holes.fits"):
        h = fits.getheader(tmp_path / "out" / name)
        assert h["KSZBACK"] == "car"
        g, _, _ = read_map_file(tmp_path / "out" / name)
        assert type(g) is CarGeometry and g.same_grid(geom)
    assert fits.getheader(tmp_path / "out" / "point_sources.fits", 1)["KSZBACK"] == "car"
    w = fits.getdata(tmp_path / "out" / "holes.fits")
    assert w.min() == 0.0 and w.max() == 1.0


@pytest.mark.slow
def test_simulate_sources_ilc_chain_on_car(tmp_path):
    from astropy.io import fits

    from ksztri_infer.cli import main

    (tmp_path / "sky.yaml").write_text(
        "geometry: {kind: car, res_arcmin: 3.0, dec_range_deg: [-2, 2], ra_range_deg: [0, 4]}\nlmax: 2000\n")
    (tmp_path / "src.yaml").write_text("filter: {lmax: 2000}\n")
    (tmp_path / "ilc.yaml").write_text("lmax: 2000\nfourier_mask: {enabled: false}\n")
    assert main(["simulate", "--config", str(tmp_path / "sky.yaml"), "--out", str(tmp_path / "sky"),
                 "--seed", "0", "--quiet"]) in (0, None)
    assert main(["sources", "--config", str(tmp_path / "src.yaml"), "--maps", str(tmp_path / "sky"),
                 "--out", str(tmp_path / "src")]) in (0, None)
    assert fits.getheader(tmp_path / "src" / "maps" / "f150_split0.fits")["KSZBACK"] == "car"
    assert main(["ilc", "--config", str(tmp_path / "ilc.yaml"), "--maps", str(tmp_path / "src"),
                 "--out", str(tmp_path / "ilc")]) in (0, None)
    outs = sorted((tmp_path / "ilc").rglob("*.fits"))
    assert outs and all(fits.getheader(p).get("KSZBACK") == "car" for p in outs if "split" in p.name)
