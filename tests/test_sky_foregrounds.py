"""Foregrounds and kSZ: SEDs, source counts, and each component's power against its input."""

import numpy as np
import pytest
from astropy import units as u
from scipy import integrate, stats

from ksztri_infer.flatsky import ARCMIN, Binner, FlatSkyGeometry, spectrum_to_grid
from ksztri_infer.sky import (
    ClusterPopulation,
    DustyPopulation,
    PowerLawCounts,
    RadioPopulation,
    SkySimulator,
    dbdt,
    gnfw_fourier_profile,
    paint_point_sources,
    paint_y,
    patchy_ksz,
    pksz_spectrum,
    stream,
    tsz_sed,
    uk_per_jy_sr,
)
from ksztri_infer.sky.seds import T_CMB, cib_sed_cmb, mbb_flux_ratio, planck_bnu

GEOM = FlatSkyGeometry((256, 256), 1.0)
EDGES = np.linspace(400, 9000, 9)


# ------------------------------------------------------------------------ SEDs
@pytest.mark.parametrize("nu", [97.0, 149.0, 217.0, 353.0, 545.0])
def test_dbdt_matches_astropy_equivalency(nu):
    """dB/dT from our formula equals astropy's thermodynamic_temperature equivalency."""
    ref = (1 * u.K).to(u.Jy / u.sr, equivalencies=u.thermodynamic_temperature(
        nu * u.GHz, T_cmb=T_CMB * u.K)).value
    assert abs(dbdt(nu) / ref - 1) < 1e-6
    # and against a numerical derivative of the Planck function
    h = 1e-4
    num = (planck_bnu(nu, T_CMB + h) - planck_bnu(nu, T_CMB - h)) / (2 * h)
    assert abs(dbdt(nu) / num - 1) < 1e-6


def test_tsz_sed_null_and_limits():
    from scipy.optimize import brentq

    null = brentq(lambda n: tsz_sed(n), 150, 300)
    assert abs(null - 217.5) < 0.6  # the classic tSZ null ≈ 217-218 GHz
    assert abs(tsz_sed(1.0) + 2) < 1e-3  # Rayleigh-Jeans limit f → −2
    assert tsz_sed(143.0) < 0 < tsz_sed(353.0)


def test_cib_sed_is_mbb_in_cmb_units():
    nu = np.array([97.0, 149.0, 217.0, 353.0, 545.0])
    beta, t = 1.2, 24.0
    inten = nu ** (3 + beta) / np.expm1(6.62607015e-34 * nu * 1e9 / (1.380649e-23 * t))
    ref = inten / dbdt(nu)
    np.testing.assert_allclose(cib_sed_cmb(nu, 149.0, beta, t), ref / ref[1], rtol=1e-10)


# ----------------------------------------------------------------- source counts
def test_power_law_counts_and_poisson_numbers():
    """Drawn fluxes follow dN/dS (KS test vs the analytic CDF, binned chi²) and the
    number of sources on the patch is Poisson with mean ∫ dN/dS dS · A."""
    counts = PowerLawCounts(n0=2.0e2, slope=2.3, s_min=1e-3, s_max=1.0)
    pop = RadioPopulation(counts, 148.0)
    lam = pop.mean_number(GEOM.area)
    assert lam == pytest.approx(counts.n0 * (1e-3 ** -1.3 - 1.0) / 1.3 * GEOM.area)
    ns, fluxes = [], []
    for i in range(40):
        cat = pop.draw(GEOM, stream(i, "radio"))
        ns.append(len(cat))
        fluxes.append(cat.s_ref)
    fluxes = np.concatenate(fluxes)
    assert stats.kstest(fluxes, counts.cdf).pvalue > 1e-3
    # binned: observed vs expected counts in log bins (chi² from Poisson variances)
    edges = np.geomspace(1e-3, 1.0, 9)
    obs = np.histogram(fluxes, edges)[0]
    exp = np.diff(counts.cdf(edges)) * fluxes.size
    chi2 = np.sum((obs - exp) ** 2 / exp)
    assert stats.chi2.sf(chi2, len(obs) - 1) > 1e-3
    # numbers per patch: mean and variance of a Poisson distribution
    ns = np.array(ns)
    assert abs(ns.mean() - lam) < 4 * np.sqrt(lam / ns.size)
    assert 0.5 < ns.var() / lam < 1.7
    # a wrong slope is rejected (the test can fail)
    wrong = PowerLawCounts(n0=2.0e2, slope=2.1, s_min=1e-3, s_max=1.0)
    assert stats.kstest(fluxes, wrong.cdf).pvalue < 1e-6


def test_broken_power_law_counts():
    """Counts steepening above s_break: continuous dN/dS, moments vs quadrature, KS test."""
    c = PowerLawCounts(n0=50.0, slope=2.1, s_min=5e-4, s_max=1.0, s_break=0.05, slope_bright=2.5)
    below, above = c.dnds(np.array([0.05 * (1 - 1e-9), 0.05 * (1 + 1e-9)]))
    assert below == pytest.approx(above, rel=1e-6)
    for k in (0, 1, 2):
        num = integrate.quad(lambda x, k=k: x**k * c.dnds(x), 5e-4, 1.0, points=[0.05], limit=200)[0]
        assert c.moment(k) == pytest.approx(num, rel=1e-6)
    draws = c.ppf(np.random.default_rng(3).uniform(size=50000))
    assert stats.kstest(draws, c.cdf).pvalue > 1e-3
    plain = PowerLawCounts(n0=50.0, slope=2.1, s_min=5e-4, s_max=1.0)
    assert stats.kstest(draws[draws > 0.02], lambda x: (plain.cdf(x) - plain.cdf(0.02))
                        / (1 - plain.cdf(0.02))).pvalue < 1e-3


def test_counts_calibration_to_d3000():
    pop = RadioPopulation.from_d3000(3.1, 148.0, 2.1, 5e-4, 1.0, s_cal=0.015)
    cl = pop.cl_uk(148.0, s_cut=0.015)
    assert cl * 3000 * 3001 / (2 * np.pi) == pytest.approx(3.1, rel=1e-10)
    # independent: numerical integral of S² dN/dS below the calibration flux
    num = integrate.quad(lambda s: s**2 * pop.counts.dnds(s), 5e-4, 0.015)[0]
    assert num * uk_per_jy_sr(148.0) ** 2 == pytest.approx(cl, rel=1e-6)


# ------------------------------------------------------------- Poisson spectra
def _poisson_power(pop, nu, nsim, name):
    b = Binner(GEOM, EDGES)
    meas, exact = [], []
    for i in range(nsim):
        cat = pop.draw(GEOM, stream(i, name))
        flux = pop.flux(cat, nu)
        meas.append(b.spectrum(paint_point_sources(GEOM, cat.pix, flux, nu)))
        # realisation-level expectation: Σ_pixels S_pix² / A (white), in μK²
        s_pix = np.bincount(cat.pix, weights=flux, minlength=GEOM.shape[0] * GEOM.shape[1])
        s_pix -= s_pix.mean()  # the monopole is not in the band
        exact.append(np.sum(s_pix**2) / GEOM.area * uk_per_jy_sr(nu) ** 2)
    return np.array(meas), np.array(exact)


@pytest.mark.parametrize("nu", [97.0, 149.0, 545.0])
def test_radio_power_matches_input(nu):
    pop = RadioPopulation.from_d3000(3.1, 148.0, 2.1, 2e-4, 0.01, alpha_mean=-0.6, alpha_std=0.35)
    meas, exact = _poisson_power(pop, nu, 300, "radio")
    # each realisation: a white spectrum at Σ S_pix²/A (painting and unit conversion)
    # (a few % scatter from the in-band average of cross terms of the brightest sources)
    np.testing.assert_allclose(meas.mean(1), exact, rtol=0.05)
    # ensemble: the analytic power with the log-normal SED-scatter moment, within 3%
    assert abs(meas.mean() / pop.cl_uk(nu) - 1) < 0.03


@pytest.mark.parametrize("nu", [149.0, 217.0, 545.0])
def test_dusty_power_matches_input(nu):
    pop = DustyPopulation.from_d3000(7.0, 150.0, 2.6, 2e-4, 0.005, beta_mean=1.6,
                                     beta_std=0.25, td_mean=22.0, td_lnstd=0.2)
    meas, exact = _poisson_power(pop, nu, 12, "dusty")
    np.testing.assert_allclose(meas.mean(1), exact, rtol=0.05)
    assert abs(meas.mean() / pop.cl_uk(nu) - 1) < 0.03


def test_dusty_sed_moment_against_monte_carlo():
    pop = DustyPopulation(PowerLawCounts(1.0, 2.5, 1e-3, 1e-2), 150.0, 1.5, 0.3, 24.0, 0.25)
    rng = np.random.default_rng(5)
    beta = rng.normal(1.5, 0.3, 400000)
    td = 24.0 * np.exp(rng.normal(0, 0.25, 400000))
    mc = np.mean(mbb_flux_ratio(353.0, 150.0, beta, td) * mbb_flux_ratio(545.0, 150.0, beta, td))
    assert pop._sed_moment(353.0, 545.0) == pytest.approx(mc, rel=0.01)


# --------------------------------------------------------------------- tSZ
def test_gnfw_profile_transform():
    """u(q) against a direct 2D Hankel transform of the line-of-sight projected profile."""
    from scipy.special import j0

    c, g, a, bb = 1.177, 0.3081, 1.0510, 5.4905

    def pres(r):
        return (c * r) ** -g * (1 + (c * r) ** a) ** (-(bb - g) / a)

    def yproj(t):  # projection through the sphere of radius 5
        zmax = np.sqrt(max(25 - t * t, 0))
        return 2 * integrate.quad(lambda z: pres(np.hypot(t, z)), 0, zmax, limit=200)[0]

    tt = np.linspace(1e-4, 5, 800)
    yp = np.array([yproj(t) for t in tt])
    norm = np.trapezoid(yp * tt, tt)
    for q in (0.3, 1.0, 3.0, 8.0):
        direct = np.trapezoid(yp * j0(q * tt) * tt, tt) / norm
        assert gnfw_fourier_profile(q) == pytest.approx(direct, abs=3e-3)
    assert gnfw_fourier_profile(1e-5) == pytest.approx(1.0)


def test_tsz_power_matches_input():
    kw = dict(y_min=2e-6, y_max=1e-4, slope=2.0, y_cut=5e-5, theta_pivot=1.5,
              y_pivot=1e-5, theta_slope=0.2, theta_scatter=0.3)
    pop = ClusterPopulation.from_d3000(3.42, 143.0, **kw)
    b = Binner(GEOM, EDGES)
    meas = []
    for i in range(30):
        cat = pop.draw(GEOM, stream(i, "tsz"))
        meas.append(b.spectrum(paint_y(GEOM, cat)))
    meas = np.mean(meas, 0)
    expected = b.bin(spectrum_to_grid(
        np.interp(np.arange(13000), np.geomspace(1, 13000, 200),
                  pop.cl_y(np.geomspace(1, 13000, 200))), GEOM.lmap))
    assert np.max(np.abs(meas / expected - 1)) < 0.03
    # the profile matters: point-like clusters would have a white spectrum
    assert expected[-1] < 0.5 * expected[0]
    d3000 = pop.cl_uk(np.array([3000.0]), 143.0)[0] * 3000 * 3001 / (2 * np.pi)
    assert d3000 == pytest.approx(3.42, rel=1e-6)


# -------------------------------------------------------- Gaussian CIB and kSZ
def _sim(components, **extra):
    comps = {k: {"enabled": k in components} for k in
             ("cmb", "patchy_ksz", "late_ksz", "tsz", "radio", "dusty", "cib_clustered")}
    for k, v in extra.items():
        comps[k].update(v)
    return SkySimulator({"geometry": {"shape": [256, 256], "res_arcmin": 1.0}, "lmax": 10000,
                         "components": comps})


@pytest.mark.parametrize("name", ["cib_clustered", "late_ksz", "patchy_ksz"])
def test_gaussian_like_components_match_input(name):
    sim = _sim([name])
    ch = sim.instrument.channel("p353" if name == "cib_clustered" else "f150")
    b = Binner(sim.geometry, EDGES)
    meas = []
    for i in range(24):
        common = sim.draw_common(i)
        meas.append(b.spectrum(sim.channel_sky(common, ch)))
    expected = b.bin(spectrum_to_grid(sim.expected_spectra(ch)[name], sim.geometry.lmap))
    assert np.max(np.abs(np.mean(meas, 0) / expected - 1)) < 0.03


def test_patchy_ksz_is_modulated():
    """Local power follows 1 + τ: the regression of the local g² on τ has slope 1."""
    g = FlatSkyGeometry((512, 512), 1.0)
    cl_p = pksz_spectrum(12000, 1.0)
    ell = np.arange(12001.0)
    cl_tt = np.where(ell > 0, 1e-4 / (1 + (ell / 60.0) ** 4), 0.0)  # rms τ ≈ 0.2
    t_h, tau_h, clipped = patchy_ksz(g, cl_p, cl_tt, stream(1, "g"), stream(1, "tau"))
    assert clipped < 1e-4
    t = g.harm2map(t_h)
    tau = g.harm2map(tau_h)
    # smooth T² and τ on 32×32 pixel blocks
    blk = lambda m: m.reshape(16, 32, 16, 32).mean(axis=(1, 3))  # noqa: E731
    p = blk(t**2)
    tb = blk(tau)
    slope = np.polyfit(tb.ravel(), p.ravel() / p.mean(), 1)[0]
    assert 0.85 < slope < 1.15


# ---------------------------------------------------------------- injection
def test_injected_sources_follow_their_sed():
    """A single source in each channel map: its fitted amplitude (beam template fit)
    gives the flux ratio of its SED, converted with astropy's K_CMB ↔ Jy/sr equivalency."""
    srcs = [
        {"y_arcmin": 100.0, "x_arcmin": 80.0, "flux_mjy": 50.0, "nu_ref_ghz": 150.0,
         "sed": "radio", "alpha": -0.7},
        {"y_arcmin": 180.0, "x_arcmin": 190.0, "flux_mjy": 20.0, "nu_ref_ghz": 150.0,
         "sed": "dusty", "beta": 1.6, "t_dust": 20.0},
    ]
    sim = SkySimulator({"geometry": {"shape": [256, 256], "res_arcmin": 1.0}, "lmax": 10000,
                        "components": {k: {"enabled": False} for k in
                                       ("cmb", "patchy_ksz", "late_ksz", "tsz", "radio",
                                        "dusty", "cib_clustered")} | {"point_sources": srcs}})
    g = sim.geometry
    common = sim.draw_common(0)
    for ch in sim.instrument.channels:
        m = sim.beamed_map(sim.channel_sky(common, ch), ch)
        ell = np.arange(sim.lmax + 1.0)
        sig = ch.fwhm_arcmin * ARCMIN / np.sqrt(8 * np.log(2))
        b2d = spectrum_to_grid(np.exp(-0.5 * ell * (ell + 1) * sig**2), g.lmap)
        b2d *= g.lmap <= sim.lmax
        for s in srcs:
            # template: 1 μK·sr of integrated temperature at the source pixel, beamed
            delta = np.zeros(g.shape)
            delta[int(s["y_arcmin"]), int(s["x_arcmin"])] = 1.0 / g.pixel_area
            tmpl = g.harm2map(g.map2harm(delta) * b2d)
            amp = np.sum(m * tmpl) / np.sum(tmpl**2)  # μK·sr
            flux_jy = (amp * 1e-6 * u.K).to(u.Jy / u.sr, equivalencies=u.thermodynamic_temperature(
                ch.freq_ghz * u.GHz, T_cmb=T_CMB * u.K)).value
            nu, nu0 = ch.freq_ghz, s["nu_ref_ghz"]
            if s["sed"] == "radio":
                want = s["flux_mjy"] * 1e-3 * (nu / nu0) ** s["alpha"]
            else:
                bnu = planck_bnu(nu, s["t_dust"]) / planck_bnu(nu0, s["t_dust"])
                want = s["flux_mjy"] * 1e-3 * (nu / nu0) ** s["beta"] * bnu
            assert flux_jy == pytest.approx(want, rel=1e-3), (ch.name, s["sed"])


def test_injected_cluster_follows_tsz_sed():
    """One cluster painted into y; channel maps scale as f(ν) (tSZ null near 217)."""
    sim = _sim(["tsz"])
    g = sim.geometry
    from ksztri_infer.sky.tsz import ClusterCatalog

    cat = ClusterCatalog(np.array([128.0]), np.array([128.0]), np.array([128 * 256 + 128]),
                         np.array([1e-3]), np.array([2.0]))
    common = {"bb": np.zeros(g.hshape, complex), "y": paint_y(g, cat)}
    # integrated Y: the l=0 mode of y equals Y (sr)
    assert common["y"][0, 0].real == pytest.approx(1e-3 * ARCMIN**2, rel=1e-6)
    peaks = {ch.name: sim.channel_sky(common, ch)[0, 0].real for ch in sim.instrument.channels}
    for ch in sim.instrument.channels:
        assert peaks[ch.name] == pytest.approx(
            T_CMB * 1e6 * tsz_sed(ch.freq_ghz) * 1e-3 * ARCMIN**2, rel=1e-6)
    assert peaks["f150"] < 0 < peaks["p353"]
