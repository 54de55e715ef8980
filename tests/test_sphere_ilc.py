"""The map reader's backend choice (FITS card KSZBACK) and the harmonic ILC on CAR maps
(docs/sphere.md, "Reading maps: the backend from the header" and "ILC on the sphere").

Independent routes: the reader against ``FlatSkyGeometry.from_header`` / ``CarGeometry``
built by hand; the ILC on a full-sky CAR sky drawn here from known spectra (CMB, a tSZ-like
component with the tSZ SED, white noise per channel, Gaussian beams) against the analytic
per-ℓ minimum-variance prediction 1/(aᵀC⁻¹a) (and e₁ᵀ(AᵀC⁻¹A)⁻¹e₁ for the tSZ-nulled ILC)
from the input spectra, within cosmic variance, the ILC maps' power measured by a plain
(ℓ, m) sum of pixell's alms.
"""

from __future__ import annotations

import numpy as np
import pytest

from ksztri_infer.flatsky import FlatSkyGeometry
from ksztri_infer.flatsky.spectra import gaussian_beam
from ksztri_infer.maps_backend import backend_of, band_limited, header_map_geometry
from ksztri_infer.preprocess import ArraySplitMaps, compute_ilc
from ksztri_infer.preprocess.ilc import sed_vector
from ksztri_infer.preprocess.splitmaps import find_split_maps
from ksztri_infer.readers import InputError

pytest.importorskip("pixell")

LMAX = 300
FREQS = {"f090": 97.0, "f150": 149.0, "f220": 220.0}
FWHM = {"f090": 40.0, "f150": 30.0, "f220": 25.0}  # arcmin: beams 0.5–0.8 at ℓ = 300
NOISE = {"f090": 3e-3, "f150": 2e-3, "f220": 6e-3}  # white per-split noise C_ℓ (μK²)


def _car(res=30.0, **kw):
    from ksztri_infer.sphere import CarGeometry

    return CarGeometry.from_footprint(res, **kw)


def _header(g, card=None):
    h = g.wcs.to_header()
    h["NAXIS"], h["NAXIS1"], h["NAXIS2"] = 2, g.shape[1], g.shape[0]
    if card is not None:
        h["KSZBACK"] = card
    return h


def _write(path, g, card, data=None):
    from astropy.io import fits

    data = np.random.default_rng(0).normal(size=g.shape) if data is None else data
    h = _header(g, card)
    fits.PrimaryHDU(data.astype(np.float32), header=h).writeto(path)


# ------------------------------------------------------------------- the reader
def test_header_card_chooses_the_backend():
    g = _car(60.0, dec_range_deg=[-20, 20], ra_range_deg=[340, 20])
    car = header_map_geometry(_header(g, "car"), "x.fits")
    assert type(car).__name__ == "CarGeometry" and car.same_grid(g) and car.lmax == 179  # N − 1, N = 180
    assert header_map_geometry(_header(g, "car"), "x.fits", lmax=100.2).lmax == 101
    assert header_map_geometry(_header(g, "car"), "x.fits", lmax=1e4).lmax == 179  # capped at N − 1
    ref = FlatSkyGeometry.from_header(_header(g))
    for card in (None, "flat"):  # absent: today's reader exactly
        flat = header_map_geometry(_header(g, card), "x.fits")
        assert isinstance(flat, FlatSkyGeometry) and flat.grid_key == ref.grid_key
    assert backend_of(_header(g, "flat"), "x.fits", kind="car") == "car"  # a config forces it
    with pytest.raises(InputError, match=r"x\.fits.*KSZBACK.*'healpix'"):
        header_map_geometry(_header(g, "healpix"), "x.fits")
    assert band_limited(ref, 10) is ref
    # the footprint's lowest resolved multipole is the flat patch's fundamental of the same pixels
    assert car.footprint_lmin == int(np.ceil(max(ref.fundamental) - 1e-6)) == 9  # 40° square band


def test_split_folder_reader(tmp_path):
    g = _car(60.0, dec_range_deg=[-20, 20], ra_range_deg=[340, 20])
    d = tmp_path / "car" / "maps"
    d.mkdir(parents=True)
    for k in range(2):
        _write(d / f"f150_split{k}.fits", g, "car")
    _write(tmp_path / "car" / "mask.fits", g, "car", np.ones(g.shape))
    s = find_split_maps(tmp_path / "car", lmax=50)
    assert type(s.geometry).__name__ == "CarGeometry" and s.geometry.lmax == 50
    assert s.read("f150", 1).shape == g.shape and s.mask().min() == 1.0
    assert isinstance(find_split_maps(tmp_path / "car", kind="flat").geometry, FlatSkyGeometry)
    _write(d / "f090_split0.fits", g, None)
    _write(d / "f090_split1.fits", g, None)
    with pytest.raises(InputError, match="share one backend"):
        find_split_maps(tmp_path / "car")


# ------------------------------------------------------------------ ILC on CAR
def _spectra():
    ell = np.arange(LMAX + 1, dtype=float)
    cl_cmb = 60.0 / np.maximum(ell * (ell + 1), 1.0) * (ell >= 1)  # flat D_ℓ: a stand-in for TT (μK²)
    cl_tsz = np.where(ell >= 1, 2e-2 * ((ell + 50.0) / 300.0) ** -1.0, 0.0)  # of y·T_CMB·1 (μK²)
    return ell, cl_cmb, cl_tsz


@pytest.fixture(scope="module")
def car_sky():
    """Full sky at 30′ (N = 360 rows, exact transforms to ℓ = 359): 3 channels × 2 splits."""
    g = _car(30.0, lmax=LMAX)
    rng = np.random.default_rng(7)
    _, cl_cmb, cl_tsz = _spectra()
    cmb, tsz = g.gaussian_harm(cl_cmb, rng), g.gaussian_harm(cl_tsz, rng)
    f_tsz = dict(zip(FREQS, sed_vector(list(FREQS.values()), "tsz")))
    maps = {}
    for c in FREQS:
        sky = g.filter_harm(cmb + f_tsz[c] * tsz, gaussian_beam(FWHM[c], LMAX + 1))
        noise = np.full(LMAX + 1, NOISE[c])
        maps[c] = [g.harm2map(sky + g.gaussian_harm(noise, rng)) for _ in range(2)]
    return g, ArraySplitMaps(g, maps, FREQS, FWHM), cmb


def _plain_cl(alm):
    """C_ℓ = Σ_m |a_ℓm|² mult / (2ℓ+1) of healpy-ordered alms."""
    m, ell = np.triu_indices(LMAX + 1)
    w = np.where(m == 0, 1.0, 2.0) * np.abs(alm) ** 2
    return np.bincount(ell, w, LMAX + 1) / (2 * np.arange(LMAX + 1) + 1)


def _model(variant):
    """(ℓ, the beam-deconvolved split-coadd covariance C_ℓ (nell, 3, 3) of the input spectra
    — noise of the coadd N/2 —, the SED matrix A of ``variant``)."""
    ell, cl_cmb, cl_tsz = _spectra()
    a = np.ones(3)
    f = sed_vector(list(FREQS.values()), "tsz")
    b2 = np.array([gaussian_beam(FWHM[c], LMAX + 1)[: LMAX + 1] ** 2 for c in FREQS])
    n = np.array([NOISE[c] / 2 for c in FREQS])[:, None] / b2
    cov = (np.einsum("i,j,l->lij", a, a, cl_cmb) + np.einsum("i,j,l->lij", f, f, cl_tsz)
           + np.einsum("il,ij->lij", n, np.eye(3)))
    A = np.stack([a, f], axis=1) if variant == "tsz_nulled" else a[:, None]
    return ell, cov, A


def _predicted(variant):
    """Analytic beam-deconvolved ILC power of the split-coadd: MV 1/(aᵀC⁻¹a), deprojected
    e₁ᵀ(AᵀC⁻¹A)⁻¹e₁, with C from the input spectra."""
    _, cov, A = _model(variant)
    m = np.einsum("ik,lij,jq->lkq", A, np.linalg.inv(cov[1:]), A)
    out = np.zeros(LMAX + 1)
    out[1:] = np.linalg.inv(m)[:, 0, 0]
    return out


def _analytic_ilc(g, splits, variant):
    """Alms of the split-coadd ILC with the weights of the input spectra (the independent
    route): Σ_i w_i(ℓ) T_i / B_i, w = C⁻¹A(AᵀC⁻¹A)⁻¹e₁."""
    _, cov, A = _model(variant)
    ci = np.linalg.inv(cov[1:])
    w = np.zeros((LMAX + 1, 3))
    w[1:] = np.einsum("lij,jk,lk->li", ci, A, np.linalg.inv(np.einsum("ik,lij,jq->lkq", A, ci, A))[:, :, 0])
    out = 0
    for i, c in enumerate(FREQS):
        b = gaussian_beam(FWHM[c], LMAX + 1)[: LMAX + 1]
        coadd = 0.5 * (g.map2harm(splits.read(c, 0)) + g.map2harm(splits.read(c, 1)))
        out = out + g.spectrum_on_grid(w[:, i] / b) * coadd
    return out


def test_ilc_on_car_matches_the_analytic_minimum_variance(car_sky):
    g, splits, cmb = car_sky
    cfg = {"lmax": LMAX, "smoothing": {"window": 101}, "variants": ["mv", "tsz_nulled"],
           "fourier_mask": {"enabled": False}}  # all modes (the mask's own test is below)
    res = compute_ilc(splits, cfg)
    assert type(res.geometry).__name__ == "CarGeometry" and res.geometry.lmax == LMAX
    freqs = list(FREQS.values())
    for v, seds in (("mv", ("cmb",)), ("tsz_nulled", ("cmb", "tsz"))):
        w = res.weights[v][:, 2:]
        assert np.allclose(sed_vector(freqs, "cmb") @ w, 1.0, atol=1e-10)
        if "tsz" in seds:
            assert np.allclose(sed_vector(freqs, "tsz") @ w, 0.0, atol=1e-10)
    edges = np.arange(60, LMAX + 1, 20)
    idx = np.digitize(np.arange(LMAX + 1), edges) - 1
    ok = (idx >= 0) & (idx < edges.size - 1)
    nb = np.bincount(idx[ok], (2 * np.arange(LMAX + 1) + 1)[ok], edges.size - 1)

    def binned(cl):
        return np.bincount(idx[ok], ((2 * np.arange(LMAX + 1) + 1) * cl)[ok], edges.size - 1) / nb

    _, cl_cmb, _ = _spectra()
    z = {}
    for v in ("mv", "tsz_nulled"):
        # the ILC map minus the drawn CMB is its residual (noise + foreground): its power is
        # the prediction minus C_ℓ^CMB (w·a = 1, residual uncorrelated with the CMB)
        coadd = 0.5 * (res.maps[v][0] + res.maps[v][1])
        got = binned(_plain_cl(g.map2harm(coadd) - cmb))
        for p in ("mv", "tsz_nulled"):
            exp = binned(_predicted(p) - cl_cmb)
            z[v, p] = (got - exp) / (np.sqrt(2.0 / nb) * exp)
        assert np.max(np.abs(z[v, v])) < 4 and np.mean(z[v, v] ** 2) < 2.5, (v, z[v, v])
        # sharper: the same maps through the analytic weights (no ILC bias, no weight noise)
        ideal = binned(_plain_cl(_analytic_ilc(g, splits, v) - cmb))
        assert np.max(np.abs(got - ideal) / (np.sqrt(2.0 / nb) * ideal)) < 0.5
        # the ILC's own total power (from its smoothed covariance) agrees with the analytic one
        exp_tot = binned(_predicted(v))
        assert np.max(np.abs(binned(res.spectra[f"cl_tot_{v}"]) / exp_tot - 1)) < 0.05
    # the route can fail: each residual is many σ off the other variant's prediction
    assert np.max(np.abs(z["mv", "tsz_nulled"])) > 5 and np.max(np.abs(z["tsz_nulled", "mv"])) > 5


@pytest.fixture(scope="module")
def car_band():
    """A 60° × 120° band at 30′ (ℓ ≤ 300), 3 channels × 2 splits, tapered mask."""
    full = _car(30.0, lmax=LMAX)
    band = _car(30.0, dec_range_deg=[-30, 30], ra_range_deg=[300, 60], lmax=LMAX)
    rng = np.random.default_rng(3)
    _, cl_cmb, cl_tsz = _spectra()
    cmb, tsz = full.gaussian_harm(cl_cmb, rng), full.gaussian_harm(cl_tsz, rng)
    f_tsz = dict(zip(FREQS, sed_vector(list(FREQS.values()), "tsz")))
    maps = {c: [band.harm2map(full.filter_harm(cmb + f_tsz[c] * tsz, gaussian_beam(FWHM[c], LMAX + 1))
                              + full.gaussian_harm(np.full(LMAX + 1, NOISE[c]), rng)) for _ in range(2)]
            for c in FREQS}
    ty, tx = (np.minimum(1.0, np.sin(np.pi * (np.arange(n) + 0.5) / n) * 2) ** 2 for n in band.shape)
    mask = ty[:, None] * tx[None, :]  # flat inside, tapered over the outer sixth on each side
    return band, ArraySplitMaps(band, maps, FREQS, FWHM, mask)


def test_fourier_mask_on_car_maps_filters_the_maps_and_corrects_the_spectra(car_band):
    """With ``fourier_mask.enabled`` the CAR maps' spectra come from the FFT-filtered maps
    divided by the kept fraction of modes: the same covariance as without the mask."""
    from ksztri_infer.preprocess.ilc import fourier_kept_fraction

    ell = np.array([0.0, 50.0, 100.0, 200.0, 1e6])
    phi = np.linspace(0, 2 * np.pi, 200001)[:-1]  # brute force on the circle
    brute = [np.mean((np.abs(l * np.cos(phi)) >= 90) & (np.abs(l * np.sin(phi)) >= 50)) if l else 0.0
             for l in ell]
    assert np.allclose(fourier_kept_fraction(ell, 90, 50), brute, atol=1e-4)
    band, splits = car_band
    cfg = {"lmax": LMAX, "smoothing": {"window": 101}, "variants": ["mv"]}
    on = compute_ilc(splits, {**cfg, "fourier_mask": {"enabled": True}}, keep_maps=False)
    off = compute_ilc(splits, {**cfg, "fourier_mask": {"enabled": False}}, keep_maps=False)
    sel = np.arange(150, LMAX - 39)
    for i in range(3):
        r = on.spectra["cov_coadd"][i, i, sel] / off.spectra["cov_coadd"][i, i, sel]
        assert np.max(np.abs(r - 1)) < 0.12, (i, r[::20])  # measured ≤ 0.10 near ℓ 150, ≤ 0.03 above 200
        # without the division by the kept fraction the power would be 25–45% low
        assert np.max(np.abs(r * fourier_kept_fraction(sel, 90, 50) - 1)) > 0.25
    assert not np.array_equal(on.spectra["cov_coadd"], off.spectra["cov_coadd"])
    # a common per-ℓ factor leaves the weights alone: they agree to the sampling noise (≤ 0.04)
    assert np.max(np.abs(on.weights["mv"][:, sel] - off.weights["mv"][:, sel])) < 0.06


def test_ilc_on_a_car_band_normalises_pseudo_spectra_by_w2(car_band):
    """A 60° × 120° band with a tapered mask: the ILC's ``cl_tot`` (pseudo-C_ℓ / w₂,
    w₂ = Σ a_i m_i²/4π) is the analytic MV total within its sampling error (f_sky,eff =
    w₂²/w₄ of the modes); dividing by the footprint's area fraction instead is > 5σ off."""
    band, splits = car_band
    mask = splits.mask()
    cfg = {"lmax": LMAX, "smoothing": {"window": 101}, "variants": ["mv"], "fourier_mask": {"enabled": False}}
    res = compute_ilc(splits, cfg, keep_maps=False)
    w2, w4 = band.wn(mask, 2), band.wn(mask, 4)
    assert band.footprint_lmin == 6 and np.isclose(res.w2, w2)
    ell = np.arange(60, LMAX - 39)  # below the maps' band-limit, whose edge the mask blurs
    got, exp = res.spectra["cl_tot_mv"][ell], _predicted("mv")[ell]
    # the smoothed estimate's error: 2C²/((2ℓ+1) f_sky,eff) per ℓ, averaged over the window
    sigma = exp * np.sqrt(2.0 / ((2 * ell + 1) * w2**2 / w4) / 101)
    assert np.max(np.abs(got - exp) / sigma) < 5
    fsky = band.footprint_area_sr / (4 * np.pi)
    assert np.max(np.abs(got * w2 / (fsky * exp) - 1) / (sigma / exp)) > 5


@pytest.mark.slow
def test_ksztri_ilc_command_on_simulated_car_maps(tmp_path):
    """End to end: the sphere simulator's files (KSZBACK = 'car') through ``run_ilc`` and back
    through ``load_ilc`` (≈ 15 s on one core)."""
    from astropy.io import fits

    from ksztri_infer.preprocess.ilc_maps import load_ilc, run_ilc
    from ksztri_infer.sky import SkySimulator

    sky = {"seed": 5, "lmax": 1500, "instrument": {"channels": ["f090", "f150", "p353"], "n_splits": 2},
           "geometry": {"kind": "car", "res_arcmin": 2.0, "dec_range_deg": [-3, 3], "ra_range_deg": [357, 3]}}
    SkySimulator(sky).run(tmp_path / "sky")
    cfg = {"lmax": 1500, "smoothing": {"window": 101}, "variants": ["mv", "tsz_nulled"]}
    out = run_ilc(tmp_path / "sky", tmp_path / "ilc", cfg)
    freqs = [c["freq_ghz"] for c in out["summary"]["channels"]]
    w = out["weights"]["tsz_nulled"][:, 2:]
    assert np.allclose(np.sum(w, axis=0), 1.0, atol=1e-10)
    assert np.allclose(sed_vector(freqs, "tsz") @ w, 0.0, atol=1e-9)
    head = fits.getheader(tmp_path / "ilc" / "mv" / "ilc_split1.fits")
    assert head["KSZBACK"] == "car" and head["CTYPE1"] == "RA---CAR"
    back = load_ilc(tmp_path / "ilc")  # the weights rebuilt from the stored covariance
    assert type(back.geometry).__name__ == "CarGeometry" and back.geometry.lmax == 1500
    split = find_split_maps(tmp_path / "sky", lmax=1500)
    again = back.split_maps(split, 1)["mv"]
    assert np.allclose(again, fits.getdata(tmp_path / "ilc" / "mv" / "ilc_split1.fits"), rtol=0, atol=1e-9)
