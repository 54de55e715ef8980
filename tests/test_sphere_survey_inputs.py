"""Survey inputs as ACT DR6 ships them (docs/sphere.md, "Survey inputs on the sphere";
docs/preprocess.md, "Survey inputs"): ivar-weighted coadds, beam files, the CAR pixel
window, Planck HEALPix maps to CAR in μK_CMB, the Galactic mask rotated and apodized, and
the measurement's noise modulation from ivar maps. Small synthetic files only."""

from __future__ import annotations

import numpy as np
import pytest

from ksztri_infer.cli import main
from ksztri_infer.flatsky import FlatSkyGeometry, gaussian_beam, write_map
from ksztri_infer.preprocess.ilc import deconvolve_spectra, measure_cross_spectra
from ksztri_infer.preprocess.ilc_maps import compute_ilc, load_ilc_config
from ksztri_infer.preprocess.splitmaps import find_split_maps
from ksztri_infer.preprocess.survey import (
    SurveySplitMaps,
    healpix_to_car_uk,
    ivar_coadd,
    map_unit_to_uk_cmb,
    read_beam_file,
    with_survey,
)
from ksztri_infer.readers import InputError

CHANNELS = {"f090": (97.0, 2.2), "f150": (149.0, 1.5)}


# ------------------------------------------------------------------ ivar coadd
def test_ivar_coadd_is_the_weighted_mean_and_its_noise_is_one_over_summed_ivar():
    rng = np.random.default_rng(1)
    shape, m, n_mc = (16, 16), 3, 4000
    ivars = [rng.uniform(0.2, 5.0, shape) for _ in range(m)]
    ivars[1][:4] = 0.0  # a split without data in some rows
    maps = [rng.normal(size=shape) for _ in range(m)]
    c, tot = ivar_coadd(maps, ivars)
    brute = np.zeros(shape)
    for y in range(shape[0]):  # brute force, pixel by pixel
        for x in range(shape[1]):
            w = np.array([iv[y, x] for iv in ivars])
            brute[y, x] = np.dot(w, [mp[y, x] for mp in maps]) / w.sum()
    assert np.allclose(c, brute, rtol=1e-13, atol=0)
    assert np.allclose(tot, sum(ivars))
    # noise: split k has white noise of variance 1/ivar_k; the coadd's is 1/Σ ivar_k
    sig = [np.where(iv > 0, 1 / np.sqrt(np.where(iv > 0, iv, 1)), 0.0) for iv in ivars]
    draws = np.array([ivar_coadd([s * rng.normal(size=shape) for s in sig], ivars)[0] for _ in range(n_mc)])
    ratio = draws.var(axis=0) * tot
    # each pixel's sample variance has relative error sqrt(2/n_mc) = 2.2%
    assert abs(ratio.mean() - 1) < 4 * np.sqrt(2 / n_mc / ratio.size)
    assert np.all(np.abs(ratio - 1) < 5 * np.sqrt(2 / n_mc))


def _write_splits(root, geom, rng, n_splits=3, ivar=True):
    """Two channels of a white 'CMB' plus white noise of inhomogeneous depth; ivar files."""
    maps = root / "maps"
    maps.mkdir(parents=True)
    ny, nx = geom.shape
    depth = 1.0 + 0.8 * np.sin(2 * np.pi * np.arange(nx) / nx)[None, :] * np.ones((ny, 1))
    cmb = 30 * rng.normal(size=geom.shape)
    truth = {}
    for c, (freq, fwhm) in CHANNELS.items():
        truth[c] = []
        for k in range(n_splits):
            iv = (k + 1) * depth / 25.0  # 1/μK² per pixel, differing between splits
            x = cmb + rng.normal(size=geom.shape) / np.sqrt(iv)
            write_map(maps / f"{c}_split{k}.fits", x, geom, {"FREQ": freq, "FWHM": fwhm})
            if ivar:
                write_map(maps / f"{c}_split{k}_ivar.fits", iv, geom, unit="1/uK^2")
            truth[c].append((x, iv))
    return truth


@pytest.fixture(scope="module")
def splits(tmp_path_factory):
    root = tmp_path_factory.mktemp("survey")
    geom = FlatSkyGeometry((96, 96), 2.0)
    truth = _write_splits(root, geom, np.random.default_rng(5))
    return root, geom, truth


BASE = {"lmax": 4000.0, "variants": ["mv"], "fourier_mask": {"enabled": False}}


def test_ilc_ivar_coadd_spectra_and_unchanged_without_keys(splits):
    root, geom, truth = splits
    ss = find_split_maps(root)
    plain = compute_ilc(ss, BASE, keep_maps=False)
    assert with_survey(ss, load_ilc_config(BASE).survey) is ss  # no survey keys: the set itself
    same = compute_ilc(ss, {**BASE, "survey": {"ivar": {}, "beam_files": {}}}, keep_maps=False)
    for k, v in plain.spectra.items():
        assert np.array_equal(v, same.spectra[k]), k
    cfg = {**BASE, "survey": {"ivar": {c: f"maps/{c}_split{{k}}_ivar.fits" for c in CHANNELS}}}
    res = compute_ilc(ss, cfg, keep_maps=False)
    # cov_coadd: the spectra of the brute-force inverse-variance coadds
    coadds = [geom.map2harm(ivar_coadd(*zip(*truth[c]))[0]) for c in CHANNELS]
    spec = dict(lmax=4000.0, w2=1.0, window=301, order=2)
    want = deconvolve_spectra(measure_cross_spectra(geom, coadds, **spec), [c.beam for c in res.channels],
                              1e-3)
    assert np.allclose(res.spectra["cov_coadd"], want, rtol=1e-10, atol=0)
    # the per-split noise estimate still comes from the equal-weight coadd: unchanged
    assert np.array_equal(res.spectra["noise_split"], plain.spectra["noise_split"])
    # the ivar coadd is less noisy than the equal-weight one (splits of depth 1, 2, 3 × …)
    ell = slice(1000, 3000)
    assert np.all(np.diag(res.spectra["cov_coadd"][:, :, ell].mean(-1))
                  < np.diag(plain.spectra["cov_coadd"][:, :, ell].mean(-1)))


# ------------------------------------------------------------------ beam files
def test_beam_file_reproduces_the_gaussian_beam(splits, tmp_path):
    root, geom, _ = splits
    nell = 4002
    for c, (_, fwhm) in CHANNELS.items():
        b = gaussian_beam(fwhm, 9000)
        np.savetxt(tmp_path / f"{c}_beam.txt", np.column_stack([np.arange(b.size), 2.0 * b]),
                   header="ell B_ell (not normalised: read divides by B_0)")
        assert np.allclose(read_beam_file(tmp_path / f"{c}_beam.txt", nell + 1), gaussian_beam(fwhm, nell),
                           rtol=1e-14, atol=1e-300)
    # every other ℓ only: linearly interpolated (the Gaussian is smooth on Δℓ = 2)
    ell = np.arange(0, 9000, 2)
    np.savetxt(tmp_path / "coarse.txt", np.column_stack([ell, gaussian_beam(2.2, 9000)[ell]]))
    assert np.allclose(read_beam_file(tmp_path / "coarse.txt", nell + 1), gaussian_beam(2.2, nell),
                       atol=2e-7)
    ss = find_split_maps(root)
    ref = compute_ilc(ss, BASE, keep_maps=False)
    cfg = {**BASE, "survey": {"beam_files": {c: str(tmp_path / f"{c}_beam.txt") for c in CHANNELS}}}
    res = compute_ilc(ss, cfg, keep_maps=False)
    assert np.allclose(res.weights["mv"], ref.weights["mv"], rtol=1e-10, atol=1e-14)
    # a different beam in the file is applied: the channel's deconvolved spectra change by 1/B²
    np.savetxt(tmp_path / "wide.txt", np.column_stack([np.arange(9001), gaussian_beam(3.0, 9000)]))
    cfg["survey"]["beam_files"]["f090"] = str(tmp_path / "wide.txt")
    wide = compute_ilc(ss, cfg, keep_maps=False)
    ratio = ref.spectra["cov_split"][0, 0, 2000] / wide.spectra["cov_split"][0, 0, 2000]
    assert np.isclose(ratio, (gaussian_beam(3.0, 2001)[2000] / gaussian_beam(2.2, 2001)[2000]) ** 2,
                      rtol=1e-10)


def test_survey_bad_inputs(splits, tmp_path, capsys):
    root, _, _ = splits
    np.savetxt(tmp_path / "short.txt", np.column_stack([np.arange(100), np.ones(100)]))
    with pytest.raises(InputError, match="short.txt ends at ℓ = 99"):
        read_beam_file(tmp_path / "short.txt", 4001)
    (tmp_path / "junk.txt").write_text("ell beam\n0 one\n")
    with pytest.raises(InputError, match="junk.txt is not a table of numbers"):
        read_beam_file(tmp_path / "junk.txt", 10)
    ss = find_split_maps(root)
    bad = (({"ivar": {"f090": "maps/f090_ivar.fits"}}, "survey.ivar.f090 must be a path template"),
           ({"ivar": {"f220": "x{k}.fits"}}, r"survey.ivar names channel\(s\) \['f220'\]"),
           ({"ivar": {"f090": "nope{k}.fits"}}, "nope0.fits .config key survey.ivar.f090. does"))
    for survey, msg in bad:
        with pytest.raises(ValueError, match=msg):
            compute_ilc(ss, {**BASE, "survey": survey}, keep_maps=False)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("lmax: 4000\nvariants: [mv]\nfourier_mask: {enabled: false}\n"
                   "survey: {beam_files: {f150: missing_beam.txt}}\n")
    assert main(["ilc", "--config", str(cfg), "--maps", str(root), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "beam file" in err[0] and "missing_beam.txt does not exist" in err[0]
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ pixel window
def test_pixel_window_deconvolution_against_the_analytic_sinc():
    from pixell import enmap

    from ksztri_infer.sphere.survey import deconvolve_pixel_window, pixel_window_1d

    ny, nx = 24, 40
    wy, wx = enmap.calc_window((ny, nx))
    assert np.allclose(pixel_window_1d(ny), wy, rtol=1e-14) and np.allclose(pixel_window_1d(nx), wx)
    # a field of two Fourier modes (q cycles per map, pixel units, centres at integers):
    # the map-maker's pixel holds its average over the pixel (the exact top-hat integral)
    qy, qx, ph = 5, 13, 0.7
    y, x = np.arange(ny)[:, None], np.arange(nx)[None, :]

    def top_hat(q, n, u, phase):
        k = 2 * np.pi * q / n
        return (np.sin(k * (u + 0.5) + phase) - np.sin(k * (u - 0.5) + phase)) / k

    point = np.cos(2 * np.pi * qy * y / ny + ph) * np.cos(2 * np.pi * qx * x / nx)
    averaged = top_hat(qy, ny, y, ph) * top_hat(qx, nx, x, 0.0)
    assert np.abs(averaged - point).max() > 0.1  # the window matters at these modes
    assert np.allclose(deconvolve_pixel_window(averaged), point, atol=1e-12)
    assert np.allclose(deconvolve_pixel_window(point, 1.0), averaged, atol=1e-12)
    shape, wcs = enmap.geometry(pos=np.deg2rad([[-2, -3], [2, 3]]), res=np.deg2rad(0.1), proj="car")
    rng = np.random.default_rng(0)
    m = enmap.ndmap(rng.normal(size=shape), wcs)
    assert np.allclose(deconvolve_pixel_window(m), enmap.apply_window(m, pow=-1), atol=1e-12)


def test_ilc_pixel_window_key_deconvolves_the_read_maps(splits):
    from ksztri_infer.sphere.survey import deconvolve_pixel_window

    root, _, truth = splits
    survey = load_ilc_config({"survey": {"pixel_window": ["f090"]}}).survey
    ss = SurveySplitMaps(find_split_maps(root), survey)
    assert np.array_equal(ss.read("f090", 1), deconvolve_pixel_window(truth["f090"][1][0]))
    assert np.array_equal(ss.read("f150", 1), truth["f150"][1][0])


# ------------------------------------------------------------------ units
def test_mjysr_to_uk_cmb_against_astropy():
    from astropy import units as u

    for nu in (545.0, 857.0, 353.0):
        eq = u.thermodynamic_temperature(nu * u.GHz, T_cmb=2.7255 * u.K)
        want = (1.0 * u.MJy / u.sr).to(u.uK, equivalencies=eq).value
        assert np.isclose(map_unit_to_uk_cmb("MJy/sr", nu), want, rtol=1e-9), nu
    assert 0.016 < map_unit_to_uk_cmb("MJy/sr", 545.0) / 1e6 < 0.018  # ≈ 1/58 K_CMB per MJy/sr
    assert map_unit_to_uk_cmb("K_CMB", 143.0) == 1e6 and map_unit_to_uk_cmb("uK_CMB", 143.0) == 1.0
    with pytest.raises(ValueError, match="unknown map unit 'Jy'"):
        map_unit_to_uk_cmb("Jy", 143.0)


# ------------------------------------------------------------------ HEALPix → CAR
def test_healpix_planck_like_map_to_car_keeps_power_and_orientation(tmp_path):
    import healpy
    from astropy.table import Table

    from ksztri_infer.sphere import CarGeometry

    nside, lmax = 64, 128  # ≤ 2 nside: where HEALPix's map2alm (3 iterations) is accurate
    ell = np.arange(lmax + 1)
    cl = 1e-10 / (ell + 10.0) ** 2  # K²
    np.random.seed(3)  # noqa: NPY002 (healpy's synalm draws from numpy's global generator)
    alm = healpy.synalm(cl, lmax=lmax)
    path = tmp_path / "planck_like.fits"
    healpy.write_map(path, healpy.alm2map(alm, nside), column_units="K_CMB", dtype=np.float64)
    geom = CarGeometry.from_footprint(30.0, lmax=lmax)  # full sky, 360 rows: exact to ℓ = 359
    # a pixel window table as healpy-data ships it (a synthetic one: no download here)
    pw = np.exp(-0.5 * (np.arange(3 * nside) / (2.0 * nside)) ** 2)
    (tmp_path / "pixel_window_functions").mkdir()
    Table({"TEMPERATURE": pw, "POLARIZATION": pw}).write(tmp_path / "pixel_window_functions" /
                                                         f"pixel_window_n{nside:04d}.fits")
    car = healpix_to_car_uk(path, geom, 143.0, pixwin_datapath=tmp_path)  # unit from TUNIT1, gal → equ
    got = healpy.alm2cl(np.asarray(geom.map2harm(car)))[: lmax + 1]
    # μK², the HEALPix pixel window divided out; the rotation and the CAR synthesis keep it
    want = healpy.alm2cl(alm) * 1e12 / pw[: lmax + 1] ** 2
    assert np.allclose(got[2:], want[2:], rtol=1e-5)
    kept = healpy.alm2cl(np.asarray(geom.map2harm(healpix_to_car_uk(path, geom, 143.0))))[: lmax + 1]
    assert np.allclose(kept[2:], want[2:] * pw[2: lmax + 1] ** 2, rtol=1e-5)  # no pixwin given: kept
    # orientation: a map of sin(Galactic latitude) lands on sin b of each CAR pixel (astropy)
    from astropy import units as u
    from astropy.coordinates import SkyCoord

    lon, lat = healpy.pix2ang(nside, np.arange(12 * nside**2), lonlat=True)
    healpy.write_map(tmp_path / "sinb.fits", np.sin(np.deg2rad(lat)), dtype=np.float64)
    car = healpix_to_car_uk(tmp_path / "sinb.fits", geom, 545.0, unit="MJy/sr", pixwin_datapath=tmp_path)
    dec, ra = np.rad2deg(np.asarray(geom.posmap()))
    b = SkyCoord(ra=ra.ravel() * u.deg, dec=dec.ravel() * u.deg, frame="icrs").galactic.b.rad
    expect = map_unit_to_uk_cmb("MJy/sr", 545.0) * np.sin(b).reshape(geom.shape) / pw[1]
    # (HEALPix's quadrature error, ~1e-6 per alm, peaks at its grid's poles: 2e-4 at the NGP)
    assert np.abs(car - expect).max() < 1e-3 * np.abs(expect).max()
    assert np.abs(car - expect).mean() < 1e-5 * np.abs(expect).max()


# ------------------------------------------------------------------ Galactic mask
def test_galactic_mask_rotated_and_cosine_apodized(tmp_path):
    import healpy
    from astropy import units as u
    from astropy.coordinates import SkyCoord

    from ksztri_infer.preprocess.survey import galactic_mask
    from ksztri_infer.sphere import CarGeometry

    nside, bcut, apod = 256, 20.0, 3.0
    _, lat = healpy.pix2ang(nside, np.arange(12 * nside**2), lonlat=True)
    healpy.write_map(tmp_path / "gal.fits", (np.abs(lat) > bcut).astype(float), nest=False, dtype=np.float32)
    # a patch across the Galactic plane near the anticentre, and the north Galactic pole
    geom = CarGeometry.from_footprint(10.0, dec_range_deg=[-10, 40], ra_range_deg=[60, 120])
    w = galactic_mask(tmp_path / "gal.fits", geom, apod)
    dec, ra = np.rad2deg(np.asarray(geom.posmap()))
    b = SkyCoord(ra=ra.ravel() * u.deg, dec=dec.ravel() * u.deg, frame="icrs").galactic.b.deg
    b = b.reshape(geom.shape)
    assert np.all(w[np.abs(b) < bcut - 0.2] == 0)  # the plane (anticentre, b ≈ 0) is masked
    assert np.all(w[np.abs(b) > bcut + apod + 0.3] == 1)
    assert (np.abs(b) < bcut).sum() > 1000 and (np.abs(b) > bcut + apod + 0.3).sum() > 1000
    # the taper against ½(1 − cos(π d/r)), d = |b| − 20° the great-circle distance to the edge:
    # inverted, d within a pixel (10′) plus the HEALPix edge (14′) of the truth
    taper = (w > 0) & (w < 1)
    d = apod / np.pi * np.arccos(1 - 2 * w[taper])
    assert taper.sum() > 500 and np.abs(d - (np.abs(b[taper]) - bcut)).max() < 0.3
    pole = CarGeometry.from_footprint(10.0, dec_range_deg=[20, 34], ra_range_deg=[185, 200])
    assert np.all(galactic_mask(tmp_path / "gal.fits", pole, apod) == 1)  # around the NGP, kept
    centre = CarGeometry.from_footprint(10.0, dec_range_deg=[-32, -26], ra_range_deg=[263, 270])
    assert np.all(galactic_mask(tmp_path / "gal.fits", centre, apod) == 0)  # the Galactic centre
    with pytest.raises(InputError, match="Galactic mask .*missing.fits does not exist"):
        galactic_mask(tmp_path / "missing.fits", pole, apod)


# ------------------------------------------------------------------ noise model
def test_noise_modulation_from_ivar_is_one_over_sqrt_ivar():
    from ksztri_infer.measure.noise_modulation import noise_modulation_from_ivar

    geom = FlatSkyGeometry((128, 128), 2.0)
    x = np.arange(128)[None, :] * np.ones((128, 1))
    sigma = 1.0 + 0.5 * np.sin(2 * np.pi * x / 128)  # rms varying on the patch scale
    ivars = {"mv": [1 / sigma**2, 4 / sigma**2, np.ones(geom.shape)]}
    mask = np.ones(geom.shape)
    r = noise_modulation_from_ivar(geom, geom, ivars, mask, fwhm_arcmin=4.0)["mv"]
    want = sigma / np.sqrt(np.mean(sigma**2))  # ⟨r²⟩ = 1
    assert np.allclose(r[0], want, rtol=2e-3) and np.allclose(r[1], want, rtol=2e-3)
    assert np.allclose(r[2], 1.0, atol=1e-12)


def test_ilc_writes_its_maps_ivar_and_it_matches_monte_carlo(splits, tmp_path):
    from ksztri_infer.preprocess.ilc_coadd import ilc_ivar_maps
    from ksztri_infer.preprocess.ilc_maps import run_ilc

    root, geom, truth = splits
    cfg = {**BASE, "survey": {"ivar": {c: f"maps/{c}_split{{k}}_ivar.fits" for c in CHANNELS}}}
    out = run_ilc(root, tmp_path / "ilc", cfg)
    only = {"ivar": {"f090": cfg["survey"]["ivar"]["f090"]}}  # a channel subset keeps its inputs
    one = run_ilc(root, tmp_path / "one", {**cfg, "channels": ["f090"], "survey": only})
    assert one["summary"]["ivar_maps"] == [f"mv/ivar_split{k}.fits" for k in range(3)]
    assert out["summary"]["ivar_maps"] == [f"mv/ivar_split{k}.fits" for k in range(3)]
    ss = with_survey(find_split_maps(root), load_ilc_config(cfg).survey)
    res = compute_ilc(ss, cfg, keep_maps=False)
    iv = ilc_ivar_maps(res, ss, 1)["mv"]
    from astropy.io import fits

    assert np.allclose(fits.getdata(tmp_path / "ilc" / "mv" / "ivar_split1.fits"), iv, rtol=1e-12)
    # noise-only channel maps of split 1's depth through the ILC filters: variance 1/ivar_ILC
    rng = np.random.default_rng(11)
    draws = np.array([res.combine_maps({c: rng.normal(size=geom.shape) / np.sqrt(truth[c][1][1])
                                        for c in CHANNELS})["mv"] for _ in range(24)])
    ratio = np.mean(draws**2, axis=0) * iv  # zero-mean noise; the depth varies slowly along x
    assert abs(ratio.mean() - 1) < 0.03
    cols = ratio.reshape(geom.shape).mean(axis=0)  # per column (depth varies along x)
    assert np.all(np.abs(np.convolve(cols, np.ones(8) / 8, "valid") - 1) < 0.12)
    # the measurement reads them (noise_model: inhomogeneous), every file checked
    from ksztri_infer.measure.map_reader import read_geometry
    from ksztri_infer.measure.noise_modulation import read_noise_ivars
    from ksztri_infer.measure.preparation import _ilc_has_ivar

    native = read_geometry(tmp_path / "ilc" / "mv" / "ilc_split0.fits")
    assert _ilc_has_ivar(tmp_path / "ilc" / "ilc.json")
    got = read_noise_ivars(tmp_path / "ilc", native, ["mv"], 3)
    assert np.allclose(got["mv"][1], iv, rtol=1e-12)
    with pytest.raises(InputError, match="ivar_split3.fits"):
        read_noise_ivars(tmp_path / "ilc", native, ["mv"], 4)
    # without survey keys ilc.json records the config as before the section existed
    plain = run_ilc(root, tmp_path / "plain", BASE)
    assert "survey" not in plain["summary"]["config"] and "ivar_maps" not in plain["summary"]
    assert not _ilc_has_ivar(tmp_path / "plain" / "ilc.json")
    assert not list((tmp_path / "plain" / "mv").glob("ivar_*"))


def test_cli_survey_planck_and_galmask(tmp_path, capsys):
    import healpy
    from astropy.io import fits

    from ksztri_infer.maps_backend import output_cards
    from ksztri_infer.preprocess.survey import galactic_mask
    from ksztri_infer.sphere import CarGeometry

    geom = CarGeometry.from_footprint(60.0, dec_range_deg=[-40, 40], ra_range_deg=[30, 150], lmax=60)
    cards, wcs = output_cards(geom)
    write_map(tmp_path / "like.fits", np.ones(geom.shape), geom, cards, wcs=wcs)
    nside = 32
    _, lat = healpy.pix2ang(nside, np.arange(12 * nside**2), lonlat=True)
    healpy.write_map(tmp_path / "gal.fits", (np.abs(lat) > 20).astype(float), dtype=np.float64)
    healpy.write_map(tmp_path / "p545.fits", 0.3 * np.sin(np.deg2rad(lat)), column_units="MJy/sr",
                     dtype=np.float64)
    common = ["--like", str(tmp_path / "like.fits"), "--quiet"]
    assert main(["survey", "galmask", "--healpix", str(tmp_path / "gal.fits"), "--apod-deg", "5",
                 "--out", str(tmp_path / "mask.fits"), *common]) == 0
    with fits.open(tmp_path / "mask.fits") as h:
        assert h[0].header["KSZBACK"] == "car"
        assert np.array_equal(h[0].data, galactic_mask(tmp_path / "gal.fits", CarGeometry(geom.shape, wcs),
                                                       5.0))
    healpy.write_map(tmp_path / "gal_nest.fits", healpy.reorder((np.abs(lat) > 20).astype(float), r2n=True),
                     nest=True, dtype=np.float64)  # Planck's masks are NESTED
    assert np.array_equal(galactic_mask(tmp_path / "gal_nest.fits", geom, 5.0),
                          galactic_mask(tmp_path / "gal.fits", geom, 5.0))
    assert main(["survey", "planck", "--healpix", str(tmp_path / "p545.fits"), "--freq", "545",
                 "--out", str(tmp_path / "p545_car{k}.fits"), "--splits", "2", *common]) == 0
    car0, car1 = (fits.getdata(tmp_path / f"p545_car{k}.fits") for k in (0, 1))
    assert np.array_equal(car0, car1)
    (tmp_path / "p545_car1.fits").rename(tmp_path / "p545_car.fits")
    with fits.open(tmp_path / "p545_car.fits") as h:
        assert h[0].header["FREQ"] == 545.0 and h[0].header["KSZBACK"] == "car"
        assert np.isclose(np.abs(h[0].data).max(), 0.3 * map_unit_to_uk_cmb("MJy/sr", 545.0), rtol=0.05)
    assert main(["survey", "planck", "--healpix", str(tmp_path / "p545.fits"), "--freq", "545",
                 "--uk-per-unit", "2.0", "--out", str(tmp_path / "p2.fits"), *common]) == 0
    assert np.allclose(fits.getdata(tmp_path / "p2.fits") * map_unit_to_uk_cmb("MJy/sr", 545.0) / 2.0,
                       fits.getdata(tmp_path / "p545_car.fits"), rtol=1e-10, atol=1e-8)
    capsys.readouterr()
    assert main(["survey", "planck", "--healpix", str(tmp_path / "p545.fits"), "--freq", "545",
                 "--unit", "Jy", "--out", str(tmp_path / "bad.fits"), *common]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "p545.fits" in err[0] and "unknown map unit 'Jy'" in err[0]
    assert not (tmp_path / "bad.fits").exists()


def test_measurement_noise_model_reads_the_ilc_ivar(tmp_path):
    """``noise_model: inhomogeneous`` with an ILC folder listing ``ivar_maps``: the rms comes
    from 1/sqrt(ivar) (here the true depth pattern), not from the split differences."""
    import json

    from measure_helpers import make_ilc_dir, merged_config

    from ksztri_infer.measure.noise_modulation import noise_modulation_from_ivar
    from ksztri_infer.measure.pipeline import prepare

    root = tmp_path / "ilc"

    def hits(g):
        y = np.arange(g.shape[0])[:, None] * np.ones(g.shape[1])[None, :]
        return 1 + 0.8 * np.cos(2 * np.pi * 4 * y / g.shape[0])

    g = make_ilc_dir(root, seed=5, shape=(96, 96), noise_uk=60.0, hits=hits)
    for k in range(4):
        write_map(root / "mv" / f"ivar_split{k}.fits", 0.01 * hits(g), g, unit="1/uK^2")
    from astropy.io import fits

    mask = fits.getdata(root / "mask.fits").astype(float)
    (root / "ilc.json").write_text(json.dumps({"w2": g.wn(mask, 2),
                                               "ivar_maps": [f"mv/ivar_split{k}.fits" for k in range(4)]}))
    base = {"lmin": 1500, "lmax": 2500, "L_edges": [20, 100, 200], "transfer": {"enabled": False},
            "fourier_mask": {"enabled": False}}
    cfg = merged_config(base, sims={"n_rdn0": 2, "n_cov": 6, "n_transfer": 0, "n_n1": 0,
                                    "noise_fwhm_arcmin": 6.0, "noise_model": "inhomogeneous"})
    st = prepare(root, root / "mask.fits", cfg)
    r = st.sims.noise_rms["mv"]
    want = noise_modulation_from_ivar(st.data.native, st.data.geometry, {"mv": [0.01 * hits(g)] * 4},
                                      st.data.mask, 6.0)["mv"]
    assert np.array_equal(r, want)
    w = st.data.mask
    true = 1 / hits(st.data.geometry)
    inside = w > 0.9
    assert np.corrcoef(r[0][inside] ** 2, true[inside])[0, 1] > 0.99  # split differences: ≈ 0.8
    (root / "mv" / "ivar_split2.fits").write_bytes(b"not a FITS file")
    with pytest.raises(InputError, match="ivar_split2.fits"):
        prepare(root, root / "mask.fits", cfg)


@pytest.mark.slow  # ≈ 2 s: the non-slow tests of this file stay within their 10 s
def test_car_ilc_ivar_carries_the_pixel_area(tmp_path):
    """On CAR maps of constant ivar per pixel the pixel area Ω ∝ cos δ sets the noise
    power (σ² Ω): the ILC maps' ivar ∝ 1/cos δ, checked against noise-only draws per row."""
    from ksztri_infer.maps_backend import output_cards
    from ksztri_infer.preprocess.ilc_coadd import ilc_ivar_maps
    from ksztri_infer.sphere import CarGeometry

    rng = np.random.default_rng(0)
    g = CarGeometry.from_footprint(30.0, dec_range_deg=[-60, 60], ra_range_deg=[300, 60])
    cards, wcs = output_cards(g)
    (tmp_path / "maps").mkdir()
    cmb = 50 * rng.normal(size=g.shape)
    for c, (f, b) in CHANNELS.items():
        for k in range(3):
            iv = np.full(g.shape, (k + 1) / 400.0)
            x = cmb + rng.normal(size=g.shape) / np.sqrt(iv)
            write_map(tmp_path / "maps" / f"{c}_split{k}.fits", x, g, {"FREQ": f, "FWHM": b, **cards},
                      wcs=wcs)
            write_map(tmp_path / "maps" / f"{c}_split{k}_ivar.fits", iv, g, cards, wcs=wcs)
    cfg = {"lmax": 150.0, "variants": ["mv"], "smoothing": {"window": 101},
           "fourier_mask": {"enabled": False},
           "survey": {"ivar": {c: f"maps/{c}_split{{k}}_ivar.fits" for c in CHANNELS},
                      "pixel_window": list(CHANNELS)}}
    ss = with_survey(find_split_maps(tmp_path, lmax=150.0), load_ilc_config(cfg).survey)
    res = compute_ilc(ss, cfg, keep_maps=False)
    iv = ilc_ivar_maps(res, ss, 0)["mv"]
    dec = np.deg2rad(g.dec_ra()[0])
    assert np.allclose(iv * np.cos(dec)[:, None], (iv * np.cos(dec)[:, None]).mean(), rtol=1e-3)
    draws = np.array([res.combine_maps({c: 20.0 * rng.normal(size=g.shape) for c in CHANNELS})["mv"]
                      for _ in range(24)])
    rows = (np.mean(draws**2, axis=0) * iv).mean(axis=1)  # 1 within the MC error (≈ 2–3 % per row)
    assert abs(rows.mean() - 1) < 0.04 and np.all(np.abs(rows[10:-10] - 1) < 0.1)
