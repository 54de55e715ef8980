"""The simulator on the sphere (``geometry.kind: car``, docs/sphere.md "Simulator on the sphere").

Independent routes: spectra from the alms by a plain (ℓ, m) sum here (not the backend's
binner), the expected spectra of the config's models, cosmic variance 2C²/N_modes plus the
Poisson trispectrum of the drawn catalogues, pixell's reader, astropy's Galactic frame,
scipy-free point transforms checked against Y_ℓm, the modulation measured in pixels.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from ksztri_infer.config import ConfigError
from ksztri_infer.profiles import gnfw_fourier_profile
from ksztri_infer.seds import T_CMB, tsz_sed, uk_per_jy_sr
from ksztri_infer.seeding import stream
from ksztri_infer.sky import SkySimulator, load_config
from ksztri_infer.sky.ksz import modulate

pytest.importorskip("pixell")

ARCMIN = np.pi / 180 / 60
LMAX = 300
#: a light sky: few bright clusters and sources (the Poisson trispectrum stays small)
COMP = {"tsz": {"y_min_arcmin2": 3e-5}, "radio": {"s_min_mjy": 5.0, "s_max_mjy": 100.0, "alpha_std": 0.0},
        "dusty": {"s_min_mjy": 2.0, "s_max_mjy": 20.0, "beta_std": 0.0, "td_lnstd": 0.0}}
FULL = {"seed": 11, "geometry": {"kind": "car", "res_arcmin": 30.0}, "lmax": LMAX,
        "instrument": {"channels": ["f150", "p353"]}, "components": COMP}
PATCH = {**FULL, "geometry": {"kind": "car", "res_arcmin": 30.0, "dec_range_deg": [-10.0, 10.0],
                              "ra_range_deg": [350.0, 10.0]},
         "mask": {"apod_arcmin": 120.0, "holes": [[600.0, 600.0, 60.0]]}}


def cl_of(alm, blm=None, lmax=LMAX):
    """C_ℓ = Σ_m Re(a b*) / (2ℓ+1) of healpy-ordered alms (m-major: the rows of triu)."""
    blm = alm if blm is None else blm
    m, ell = np.triu_indices(lmax + 1)
    w = np.where(m == 0, 1.0, 2.0) * (alm * np.conj(blm)).real
    return np.bincount(ell, w, lmax + 1) / (2 * np.arange(lmax + 1) + 1)


EDGES = np.arange(20, LMAX + 1, 20)


def binned(cl):
    """Mode-weighted bin means of an ℓ-indexed array, and the modes per bin."""
    ell = np.arange(LMAX + 1)
    idx = np.digitize(ell, EDGES) - 1
    ok = (idx >= 0) & (idx < EDGES.size - 1)
    n = np.bincount(idx[ok], (2 * ell + 1)[ok], EDGES.size - 1)
    return np.bincount(idx[ok], ((2 * ell + 1) * cl[: LMAX + 1])[ok], EDGES.size - 1) / n, n


def zscores(measured, expected, extra_var=0.0):
    got, n = binned(measured)
    exp, _ = binned(expected)
    return (got - exp) / np.sqrt(2 * exp**2 / n + extra_var)


@pytest.fixture(scope="module")
def patch():
    return SkySimulator(PATCH)


@pytest.fixture(scope="module")
def full():
    sim = SkySimulator(FULL)
    return sim, sim.draw(keep_components=True)


def test_car_config_builds_the_sphere_simulator_with_its_footprint(patch):
    sim = patch
    assert type(sim).__name__ == "SphereSkySimulator" and sim.backend == "car"
    g = sim.geometry
    assert tuple(g.shape) == (40, 41) and g.lmax == LMAX  # the pixel centres in the closed ranges
    from ksztri_infer.sphere.simtools import car_axes, footprint_box

    dec, ra = car_axes(g.shape, g.wcs)
    ra = np.mod(np.rad2deg(ra) + 180, 360) - 180  # wraps through 0°: within ±10° (to a pixel)
    assert np.all(np.abs(ra) <= 10.5) and np.all(np.abs(np.rad2deg(dec)) <= 10.5)
    assert np.ptp(ra) == pytest.approx(20.0) and np.ptp(np.rad2deg(dec)) == pytest.approx(20.0 - 0.5)
    box = footprint_box(g.shape, g.wcs)  # the region the positions are drawn on
    exact = np.deg2rad(20.5) * 2 * np.sin(np.deg2rad(10.0))
    assert box["area_sr"] == pytest.approx(exact, rel=1e-9)
    assert g.footprint_area_sr == pytest.approx(box["area_sr"], rel=1e-6)
    assert sim.sky_area_sr == g.footprint_area_sr


@pytest.mark.parametrize("geometry, key", [
    ({"kind": "sphere"}, "geometry.kind"),
    ({"kind": "car", "res_arcmin": 7.0}, "geometry.res_arcmin"),
    ({"kind": "car", "res_arcmin": 36.0}, "lmax"),
    ({"kind": "car", "dec_range_deg": [10.0, -10.0]}, "geometry.dec_range_deg"),
    ({"kind": "car", "dec_range_deg": [-95.0, 10.0]}, "geometry.dec_range_deg"),
    ({"kind": "car", "dec_range_deg": [0.0]}, "geometry.dec_range_deg"),
    ({"kind": "car", "ra_range_deg": [10.0, 10.0]}, "geometry.ra_range_deg"),
    ({"kind": "car", "ra_range_deg": ["a", 10.0]}, "geometry.ra_range_deg"),
    ({"kind": "flat", "ra_range_deg": [0.0, 10.0]}, "geometry.ra_range_deg"),
])
def test_bad_geometry_is_one_error_naming_the_key(geometry, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config({**FULL, "geometry": {**FULL["geometry"], **geometry}})


def test_car_only_options_are_refused_on_the_wrong_backend():
    with pytest.raises(ConfigError, match=r"mask\.galactic_cut_deg"):
        load_config({"mask": {"galactic_cut_deg": 20.0}})
    with pytest.raises(ConfigError, match=r"output\.apply_fourier_mask"):
        load_config({**FULL, "output": {"apply_fourier_mask": True}})
    with pytest.raises(ConfigError, match=r"mask\.galactic_cut_deg"):
        load_config({**FULL, "mask": {"galactic_cut_deg": 90.0}})


def test_cli_bad_geometry_exits_2_with_one_line(tmp_path, capsys):
    from ksztri_infer.cli import main

    cfg = tmp_path / "sky.yaml"
    cfg.write_text("geometry: {kind: car, res_arcmin: 30.0, dec_range_deg: [5, -5]}\n")
    assert main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "geometry.dec_range_deg" in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("ranges", [{}, {"dec_range_deg": [-30.0, 50.0], "ra_range_deg": [300.0, 40.0]}])
def test_point_transform_is_the_conjugate_spherical_harmonic_sum(ranges):
    """Σ_i w_i Y*_ℓm(n̂_p(i)) at the pixel centres, against associated Legendre functions
    (full sky and an RA-wrapping band)."""
    from math import factorial

    from scipy.special import lpmv

    from ksztri_infer.sphere import CarGeometry
    from ksztri_infer.sphere.simtools import car_axes, pixel_delta_alm

    lmax = 12
    g = CarGeometry.from_footprint(180.0 / 32, lmax=lmax, **ranges)
    rng = np.random.default_rng(1)
    pix = rng.integers(0, g.shape[0] * g.shape[1], 6)
    w = rng.normal(size=6)
    alm = pixel_delta_alm(g.shape, g.wcs, pix, w, lmax)
    dec_ax, ra_ax = car_axes(g.shape, g.wcs)
    dec, ra = dec_ax[pix // g.shape[1]], ra_ax[pix % g.shape[1]]
    for ell, m in ((0, 0), (3, 0), (5, 2), (12, 7), (12, 12)):
        norm = np.sqrt((2 * ell + 1) / (4 * np.pi) * factorial(ell - m) / factorial(ell + m))
        ylm = norm * lpmv(m, ell, np.sin(dec)) * np.exp(1j * m * ra)
        ref = np.sum(w * np.conj(ylm))
        assert alm[m * (2 * lmax + 1 - m) // 2 + ell] == pytest.approx(ref, rel=1e-9, abs=1e-11)


def test_cluster_painting_matches_each_clusters_exact_profile(full):
    """Binned in ln θ500 with the Taylor term: within 1e-3 of Σ_i Y_i u(ℓ θ_i) Y*_ℓm(n̂_i)
    (without the Taylor term the error would be ~10%)."""
    from ksztri_infer.sky.sphere_fields import SphereClusterCatalog, paint_y
    from ksztri_infer.sphere.simtools import pixel_delta_alm

    sim, _ = full
    g = sim.geometry
    theta = np.array([1.0, 1.3, 2.2, 4.0, 7.5])
    y = np.array([1e-4, 3e-4, 1e-3, 2e-3, 5e-3])
    pix = np.array([1000, 50000, 90000, 150000, 250000])
    cat = SphereClusterCatalog(np.zeros(5), np.zeros(5), pix, y, theta)
    got = paint_y(g, cat, bin_width=0.2)
    ell = np.arange(LMAX + 1)
    m, ells = np.triu_indices(LMAX + 1)
    ref = sum(y[i] * ARCMIN**2 * gnfw_fourier_profile(ell * theta[i] * ARCMIN)[ells]
              * pixel_delta_alm(g.shape, g.wcs, pix[i:i + 1], [1.0], LMAX) for i in range(5))
    assert np.max(np.abs(got - ref)) < 1e-3 * np.max(np.abs(ref))


def test_every_component_spectrum_matches_its_input_full_sky(full):
    """Gaussian components: |z| < 4.5 per bin with σ² = 2C²/N; Poisson ones (tSZ, radio,
    dusty) also carry the trispectrum Σ_i s_i(ℓ)⁴/(4π)² of the drawn catalogue. A 10%
    error of any amplitude would fail (checked for two of them)."""
    sim, r = full
    ch = sim.instrument.channel("f150")
    exp = sim.expected_spectra(ch)
    parts = r.channel_components["f150"]
    assert set(parts) == {"cmb", "patchy_ksz", "late_ksz", "tsz", "cib_clustered", "radio", "dusty"}
    nu = ch.freq_ghz
    tri = {}
    for name, pop in (("radio", sim.radio), ("dusty", sim.dusty)):
        s = pop.flux(r.catalog[name], nu) * uk_per_jy_sr(nu)
        tri[name] = np.sum(s**4) / (4 * np.pi) ** 2
    cat = r.catalog["clusters"]
    centres = 0.5 * (EDGES[1:] + EDGES[:-1])
    yu = (cat.y_int * ARCMIN**2 * T_CMB * 1e6 * tsz_sed(nu))[:, None] * gnfw_fourier_profile(
        centres[None, :] * cat.theta500[:, None] * ARCMIN)
    tri["tsz"] = np.sum(yu**4, axis=0) / (4 * np.pi) ** 2
    worst = {}
    for name, alm in parts.items():
        z = zscores(cl_of(alm), exp[name], tri.get(name, 0.0))
        worst[name] = float(np.max(np.abs(z)))
    assert max(worst.values()) < 4.5, worst
    for name in ("late_ksz", "cib_clustered"):
        z = zscores(cl_of(parts[name]), 1.1 * exp[name])
        assert np.sum(z**2) > 3 * z.size, name  # the test sees a 10% amplitude error


def test_noise_spectra_splits_and_shared_planck_maps():
    """Homogeneous here: a hit map would couple the steep 1/f power into higher ℓ (the
    inhomogeneity has its own test, in pixels)."""
    sim = SkySimulator({**FULL, "instrument": {**FULL["instrument"], "inhomogeneous_noise": False}})
    r = sim.draw(components=["noise"])
    g = sim.geometry
    ch = sim.instrument.channel("f150")
    nl = ch.noise_spectrum(LMAX, sim.n_splits, per_split=True)
    a0, a1 = (g.map2harm(np.asarray(r.maps["f150"][k])) for k in (0, 1))
    # white (pixels) + 1/f (harmonic), over the hit map: ⟨1/h⟩ = 1 keeps the power N_ℓ
    z = zscores(cl_of(a0), nl)
    assert np.max(np.abs(z)) < 5, z
    assert binned(nl)[0][0] > 3 * binned(nl)[0][-1]  # the 1/f part is seen at low ℓ
    zc = binned(cl_of(a0, a1))[0] / (binned(nl)[0] / np.sqrt(binned(nl)[1]))
    assert np.max(np.abs(zc)) < 5  # independent splits
    p = r.maps["p353"]
    assert all(m is p[0] for m in p) and sim.n_splits == 4  # Planck: one map in every split


def test_inhomogeneous_white_noise_follows_the_hit_map():
    cfg = {**FULL, "instrument": {"channels": ["f150"], "overrides": {"f150": {"lknee": 0.0}},
                                  "hit_scatter": 0.5}}
    sim = SkySimulator(cfg)
    r = sim.draw(components=["noise"])
    g = sim.geometry
    a = np.broadcast_to(g.pixel_areas(), g.shape)
    h = r.hits
    assert np.sum(a / h) / np.sum(a) == pytest.approx(1.0, rel=1e-12)
    assert np.std(np.log(h)) == pytest.approx(0.5, rel=0.1)
    w2 = (sim.instrument.channel("f150").split_noise_uk_arcmin(4) * ARCMIN) ** 2
    m = np.asarray(r.maps["f150"][0])
    x = m**2 * a * h / w2  # unit variance per pixel if σ_i² = w²/(a_i h_i)
    assert np.mean(x) == pytest.approx(1.0, abs=5 * np.sqrt(2 / x.size))
    lo, hi = h < np.median(h), h >= np.median(h)  # and not merely on average
    assert np.mean(x[lo]) == pytest.approx(np.mean(x[hi]), abs=0.02)
    dec = np.broadcast_to(np.abs(g.dec_ra()[0])[:, None], g.shape)  # nor only at one pixel size
    assert np.mean(x[dec < 30]) == pytest.approx(1.0, abs=0.02)
    assert np.mean(x[dec > 60]) == pytest.approx(1.0, abs=0.02)
    assert np.mean((m**2 * a)[lo]) > 1.3 * np.mean((m**2 * a)[hi])


def test_beamed_map_spectrum():
    """A 30′ beam (B_ℓ² = 0.3 at ℓ = 300) so that a missing or wrong beam fails."""
    sim = SkySimulator({**FULL, "instrument": {"channels": ["f150"],
                                               "overrides": {"f150": {"fwhm_arcmin": 30.0}}}})
    r = sim.draw(channels=["f150"], components=["late_ksz"])
    g = sim.geometry
    ch = sim.instrument.channel("f150")
    b = sim.beam(ch)
    got = cl_of(g.map2harm(np.asarray(r.maps["f150"][0])))
    z = zscores(got / b**2, sim.expected_spectra(ch)["late_ksz"])
    assert np.max(np.abs(z)) < 4.5


def test_tau_field_and_modulation_are_known():
    cfg = {**FULL, "components": {**COMP, "patchy_ksz": {"tautau": {"amplitude": 0.05, "l_c": 3.0,
                                                                   "slope": 4.0}}}}
    sim = SkySimulator(cfg)
    r = sim.draw(channels=["f150"], components=["patchy_ksz"], keep_components=True)
    g = sim.geometry
    tau = r.tau_map()
    # the construction: g from its stream, modulated by the drawn τ, transformed
    gmap = g.harm2map(g.gaussian_harm(sim.cl_pksz, stream(sim.cfg.seed, "patchy_ksz", "g")))
    ref = g.map2harm(modulate(gmap, tau))
    got = r.channel_components["f150"]["patchy_ksz"]
    assert np.allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    # measured in pixels: ⟨T² | τ⟩ = σ_g² (1 + τ) (a linear modulation would give slope 2)
    t2 = g.harm2map(got) ** 2
    a = np.broadcast_to(g.pixel_areas(), g.shape)
    slope, icpt = np.polyfit(tau.ravel(), t2.ravel(), 1, w=np.sqrt(a).ravel())
    assert np.std(tau) > 0.15
    assert slope / icpt == pytest.approx(1.0, abs=0.1)
    sigma2 = np.sum((2 * np.arange(LMAX + 1) + 1) * sim.cl_pksz[: LMAX + 1]) / (4 * np.pi)
    assert icpt == pytest.approx(sigma2, rel=0.05)


def test_sources_are_uniform_on_the_sphere_with_counts_from_the_footprint(full, patch):
    sim, r = full
    cat = r.catalog["dusty"]
    lam = sim.dusty.mean_number(4 * np.pi)
    assert abs(len(cat) - lam) < 5 * np.sqrt(lam)
    frac = np.mean(np.abs(cat.dec_deg) < 30.0)  # sin(30°) = ½ of the sphere
    assert frac == pytest.approx(0.5, abs=5 * np.sqrt(0.25 / len(cat)))
    rp = patch.draw(channels=["f150"], components=["dusty"])
    lam_p = patch.dusty.mean_number(patch.geometry.footprint_area_sr)
    cp = rp.catalog["dusty"]
    assert abs(len(cp) - lam_p) < 5 * np.sqrt(lam_p)
    assert np.all(np.abs(cp.dec_deg) <= 10.5) and np.all(np.abs(np.mod(cp.ra_deg + 180, 360) - 180) <= 10.5)


def test_same_seed_same_maps_and_streams_by_name(patch):
    sim = patch
    a = sim.draw(seed=4, channels=["f150"], keep_components=True)
    b = SkySimulator(PATCH).draw(seed=4, channels=["f150"])
    c = sim.draw(seed=5, channels=["f150"], components=["cmb", "noise"])
    for k in range(4):
        assert np.array_equal(a.maps["f150"][k], b.maps["f150"][k])
    assert not np.allclose(a.maps["f150"][0], c.maps["f150"][0])
    one = sim.draw(seed=4, channels=["f150"], components={"tsz": False}, keep_components=True)
    two = a
    for name in ("cmb", "late_ksz", "radio"):
        assert np.array_equal(one.channel_components["f150"][name],
                              two.channel_components["f150"][name])


def test_written_car_maps_are_read_by_pixell_with_the_backend_card(tmp_path, patch):
    from astropy.io import fits
    from pixell import enmap, wcsutils

    sim = patch
    truth = sim.run(tmp_path / "out")
    out = tmp_path / "out"
    g = sim.geometry
    r = sim.draw()
    for ch in ("f150", "p353"):
        for k in range(4):
            path = out / "maps" / f"{ch}_split{k}.fits"
            m = enmap.read_map(str(path))
            assert m.shape == tuple(g.shape) and wcsutils.equal(m.wcs, g.wcs)
            assert fits.getheader(path)["KSZBACK"] == "car"
            assert np.allclose(m, r.maps[ch][k].astype(np.float32), rtol=0, atol=1e-6)
    mask = enmap.read_map(str(out / "mask.fits"))
    assert mask.max() == pytest.approx(1.0, abs=1e-6) and mask.min() == 0.0
    tau = enmap.read_map(str(out / "tau.fits"))
    assert np.allclose(tau, r.tau_map(), atol=1e-6 * np.abs(tau).max() + 1e-12)
    t = json.loads((out / "truth.json").read_text())
    flat_keys = {"seed", "streams", "geometry", "instrument", "components", "n_clusters",
                 "patchy_ksz_clipped_fraction", "d3000_injected", "units", "injected_spectra",
                 "measured_spectra", "maps", "config", "elapsed_s"}
    assert set(t) == flat_keys and t["geometry"]["kind"] == "car" == truth["geometry"]["kind"]
    assert t["geometry"]["area_sr"] == pytest.approx(g.footprint_area_sr)
    spectra = np.load(out / "truth_spectra.npz", allow_pickle=False)
    want = {f"{c}__{k}" for c in ("f150", "p353") for k in sim.expected_spectra(
        sim.instrument.channel(c))} | {"cl_tautau", "cl_pksz"}
    assert set(spectra.files) == want
    cat = np.load(out / "catalog.npz", allow_pickle=False)
    assert {"radio_dec_deg", "radio_ra_deg", "clusters_dec_deg"} <= set(cat.files)


def test_flat_maps_carry_the_flat_backend_card(tmp_path):
    from astropy.io import fits

    cfg = {"geometry": {"shape": [32, 32], "res_arcmin": 2.0}, "lmax": 5000,
           "instrument": {"channels": ["f150"]}, "mask": {"apod_arcmin": 10.0}}
    SkySimulator(cfg).run(tmp_path / "flat")
    for name in ("maps/f150_split0.fits", "mask.fits", "tau.fits"):
        assert fits.getheader(tmp_path / "flat" / name)["KSZBACK"] == "flat"


def test_mask_footprint_taper_holes_and_galactic_cut(patch):
    from astropy import units as u
    from astropy.coordinates import SkyCoord

    from ksztri_infer.sphere.simtools import car_axes

    sim = SkySimulator({**FULL, "mask": {"apod_arcmin": 300.0, "galactic_cut_deg": 20.0}})
    g = sim.geometry
    m = sim.mask()
    dec, ra = car_axes(g.shape, g.wcs)
    rng = np.random.default_rng(0)
    iy, ix = rng.integers(0, g.shape[0], 400), rng.integers(0, g.shape[1], 400)
    b = SkyCoord(ra=ra[ix] * u.rad, dec=dec[iy] * u.rad, frame="icrs").galactic.b.deg
    assert np.all(m[iy, ix][np.abs(b) < 20.0] == 0.0)
    assert np.all(m[iy, ix][np.abs(b) > 25.01] == 1.0)
    mid = (np.abs(b) > 20.5) & (np.abs(b) < 24.5)
    assert np.all((m[iy, ix][mid] > 0) & (m[iy, ix][mid] < 1))
    kept = g.wn((m > 0).astype(float), 1)  # Σ a_i m_i / (4π): the kept fraction of the sphere
    assert kept == pytest.approx(1 - np.sin(np.deg2rad(20.0)), abs=0.01)
    from ksztri_infer.sphere.simtools import analysis_mask

    assert np.array_equal(m, analysis_mask(g.shape, g.wcs, 300.0, 0.0, (), 20.0, block_rows=7))
    mp = patch.mask()  # edges (apod 120′ = 4 pixels) and a 60′ hole at the centre
    assert np.all(mp[0] < 0.05) and np.all(mp[:, -1] < 0.05)
    assert mp[20, 20] == 0.0 and mp[20, 8] == 1.0 and 0 < mp[20, 17] < 1


@pytest.mark.slow
def test_lensed_cmb_on_the_sphere_matches_the_lensed_spectrum_not_the_unlensed():
    """Full sky at 7.2′, ℓ ≤ 1500: the lensed spectrum within cosmic variance, and the
    unlensed one excluded (lensing smooths the acoustic peaks by several per cent)."""
    cfg = {"seed": 3, "geometry": {"kind": "car", "res_arcmin": 7.2}, "lmax": 1499,
           "instrument": {"channels": ["f150"]}, "components": COMP}
    sim = SkySimulator(cfg)
    r = sim.draw(components=["cmb"], keep_components=True)
    alm = r.channel_components["f150"]["cmb"]
    lmax = 1499
    cl = cl_of(alm, lmax=lmax)
    edges = np.arange(100, 1301, 50)
    ell = np.arange(lmax + 1)
    idx = np.digitize(ell, edges) - 1
    ok = (idx >= 0) & (idx < edges.size - 1)
    n = np.bincount(idx[ok], (2 * ell + 1)[ok])

    def chi2(model):
        got = np.bincount(idx[ok], ((2 * ell + 1) * cl)[ok]) / n
        exp = np.bincount(idx[ok], ((2 * ell + 1) * model[: lmax + 1])[ok]) / n
        return float(np.sum((got - exp) ** 2 / (2 * exp**2 / n)))

    nb = edges.size - 1
    assert chi2(sim.spectra.tt_lensed) < nb + 5 * np.sqrt(2 * nb)
    assert chi2(sim.spectra.tt_unlensed) > 4 * nb


def test_sources_on_a_wrapping_band_have_the_expected_power(patch):
    """On the RA-wrapping band, given the drawn fluxes s_i: positions uniform on the
    footprint, painted at pixel centres, give E[C_ℓ] = S₂/(4π) + (S₁² − S₂) C^W_ℓ/Ω² exactly
    (S_k = Σ s_i^k, W_ℓm = Σ_p a_p Y*_ℓm(n̂_p) the footprint's alms, Ω its area): the
    addition theorem plus the mean field of positive sources seen through the footprint.
    The rest fluctuates with relative rms ≈ √(2/(N_ℓ f_sky)) per bin."""
    g = patch.geometry
    r = patch.draw(channels=["f150"], components=["radio", "dusty"], keep_components=True)
    omega = g.footprint_area_sr
    clw = cl_of(g.map2harm(np.ones(g.shape)))
    for name, pop in (("radio", patch.radio), ("dusty", patch.dusty)):
        s = pop.flux(r.catalog[name], 149.0) * uk_per_jy_sr(149.0)
        s1, s2 = np.sum(s), np.sum(s**2)
        want = s2 / (4 * np.pi) + (s1**2 - s2) * clw / omega**2
        got, n = binned(cl_of(r.channel_components["f150"][name]))
        exp_b = binned(want)[0]
        z = (got - exp_b) / (exp_b * np.sqrt(2 / (n * omega / (4 * np.pi))))
        assert np.max(np.abs(z)) < 4.5, (name, z)
        shot = s2 / (4 * np.pi)  # without the mean-field term the lowest bins fail
        assert np.max(np.abs((got - shot) / (shot * np.sqrt(2 / (n * omega / (4 * np.pi)))))) > 4.5
