"""``covariance.n0``: the covariance simulations debiased with their own realisation-dependent
N0 (semi-analytic or Monte Carlo) instead of the common MCN0 (docs/measurement.md,
"Bias terms")."""

import dataclasses

import numpy as np
import pytest
from measure_helpers import make_ilc_dir, merged_config

from ksztri_infer.config import ConfigError
from ksztri_infer.measure.pipeline import covariance_n0_task, prepare, run_measurement
from ksztri_infer.measure.simsets import GaussianSimSet, SplitSpectra

SMALL = {
    "lmin": 2000,
    "lmax": 3500,
    "L_edges": [150.0, 300.0, 450.0],
    "filter": {"pksz": "flat"},
    "sims": {"n_rdn0": 4, "n_cov": 6, "n_transfer": 0, "n_n1": 0, "n_rdn0_cov": 2},
    "transfer": {"enabled": False},
}


def _cfg(base=SMALL, **over):
    return merged_config(base, **over)


@pytest.fixture(scope="module")
def sky(tmp_path_factory):
    root = tmp_path_factory.mktemp("ilc_cov_n0")
    make_ilc_dir(root, seed=11)
    return root


def test_covariance_n0_config_errors_name_the_key(sky, tmp_path, capsys):
    from ksztri_infer.cli import main
    from ksztri_infer.measure.config import validate_measure_config

    cfg = validate_measure_config(None)
    assert cfg.covariance.n0 == "mcn0" and cfg.sims.n_rdn0_cov == 8
    with pytest.raises(ConfigError, match=r"covariance\.n0 must be one of \['mcn0', 'semi_analytic'"):
        validate_measure_config({"covariance": {"n0": "rdn0"}})
    with pytest.raises(ConfigError, match=r"sims\.n_rdn0_cov.*monte_carlo needs ≥ 2"):
        validate_measure_config({"covariance": {"n0": "monte_carlo"}, "sims": {"n_rdn0_cov": 1}})
    with pytest.raises(ConfigError, match=r"sims\.n_rdn0_cov must be int"):
        validate_measure_config({"sims": {"n_rdn0_cov": 2.5}})
    # one pair is fine where no Monte-Carlo RDN0 of the covariance is asked for
    validate_measure_config({"covariance": {"n0": "semi_analytic"}, "sims": {"n_rdn0_cov": 1}})
    # through the command line: one line naming the key, nothing written
    import yaml

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_cfg(covariance={"n0": "semianalytic"})))
    out = tmp_path / "never"
    rc = main(["measure", "--maps", str(sky), "--out", str(out), "--config", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "covariance.n0" in err[0], err
    assert not out.exists()


@pytest.mark.slow
def test_per_realisation_rdn0_wiring_cache_and_resume(sky, tmp_path, monkeypatch):
    """Each choice debiases the same covariance simulations (same raw spectra) with its own
    N0; only the covariance cache depends on the choice; a killed per-realisation run
    resumes to the same numbers; the process executor gives the serial numbers."""
    from ksztri_infer.measure import terms

    out = tmp_path / "o"
    res = {n0: run_measurement(sky, sky / "mask.fits", out, _cfg(covariance={"n0": n0}))
           for n0 in ("mcn0", "semi_analytic", "monte_carlo")}
    cache = out / "cache"
    assert len(list(cache.glob("sims-*"))) == 1
    assert len(list(cache.glob("covariance-*"))) == 3
    base = res["mcn0"]
    m0 = base["measurement"]
    assert m0["covariance_n0"] == "mcn0" and m0["n_sims_terms"]["covariance_rdn0"] == 0
    assert "cov_rdn0_sims" not in base["arrays"]
    raw = base["arrays"]["cov_sims_debiased"] * m0["w4"] + np.array(m0["mcn0"])
    for n0 in ("semi_analytic", "monte_carlo"):
        m, a = res[n0]["measurement"], res[n0]["arrays"]
        assert m["covariance_n0"] == n0 and m["config"]["covariance"]["n0"] == n0
        assert m["n_sims_terms"]["covariance_rdn0"] == (2 if n0 == "monte_carlo" else 0)
        np.testing.assert_allclose(a["cov_sims_raw"], raw, rtol=1e-10)
        np.testing.assert_allclose(a["cov_sims_debiased"], (a["cov_sims_raw"] - a["cov_rdn0_sims"]) / m["w4"])
        np.testing.assert_allclose(m["cov"], np.cov(a["cov_sims_debiased"], rowvar=False), rtol=1e-10)
        # the data's spectrum and bias terms do not depend on the covariance's N0
        for key in ("clkk", "rdn0", "mcn0", "rdn0_semi_analytic"):
            assert m[key] == m0[key], key
        # every simulation has its own N0, near the common MCN0 (loosely: 4 MCN0 pairs, 2 RDN0 pairs)
        n0s = a["cov_rdn0_sims"]
        assert np.all(np.std(n0s, axis=0) > 0)
        assert np.all(np.abs(n0s.mean(axis=0) / np.array(m0["mcn0"]) - 1) < 0.5)
    # Monte Carlo: the mean of the per-pair samples in the cache
    c_mc = next(p for p in cache.glob("covariance-*") if "monte_carlo" in (p / "manifest.json").read_text())
    rec = np.load(c_mc / "000003.npz")
    assert rec["rdn0_cross_pairs"].shape == (2, 2)
    np.testing.assert_allclose(rec["rdn0_cross"], rec["rdn0_cross_pairs"].mean(axis=0))

    # kill the semi-analytic covariance loop after 3 simulations; the rerun does the rest
    cfg = _cfg(covariance={"n0": "semi_analytic"})
    out2 = tmp_path / "o2"
    orig = terms.MeanFieldSubtractedSpectrum.__call__

    def dying(self, idx):
        if idx == 3:
            raise KeyboardInterrupt("killed")
        return orig(self, idx)

    monkeypatch.setattr(terms.MeanFieldSubtractedSpectrum, "__call__", dying)
    with pytest.raises(KeyboardInterrupt):
        run_measurement(sky, sky / "mask.fits", out2, cfg)
    monkeypatch.setattr(terms.MeanFieldSubtractedSpectrum, "__call__", orig)
    assert len(list((out2 / "cache").glob("covariance-*/0*.npz"))) == 3
    again = run_measurement(sky, sky / "mask.fits", out2, cfg)
    first = res["semi_analytic"]
    np.testing.assert_array_equal(again["arrays"]["cov_rdn0_sims"], first["arrays"]["cov_rdn0_sims"])
    np.testing.assert_array_equal(again["measurement"]["cov"], first["measurement"]["cov"])

    # the process executor (which sends the task to spawned workers) gives the serial numbers
    cfg = _cfg(covariance={"n0": "monte_carlo"}, executor={"kind": "processes", "processes": 2})
    par = run_measurement(sky, sky / "mask.fits", tmp_path / "o3", cfg)
    ser = res["monte_carlo"]
    np.testing.assert_allclose(par["arrays"]["cov_rdn0_sims"], ser["arrays"]["cov_rdn0_sims"], rtol=1e-12)
    np.testing.assert_allclose(par["measurement"]["cov"], ser["measurement"]["cov"], rtol=1e-12)


# A narrow filter band and wide L bins: the realisation's N0 fluctuation, coherent over the
# bins, is then a large part of the covariance. Its share of a bin's variance is about
# 4 n_L / n_ℓ (n_L, n_ℓ: the modes of the L bin and of the filter band; the band power
# scatters by sqrt(2/n_ℓ) and N0 ∝ C_tot²), here 0.2–0.5; on the default 2000–3500 band
# and L < 550 it is a few per cent, too little to see with a hundred simulations.
NARROW = {
    "lmin": 3000,
    "lmax": 3300,
    "L_edges": [150.0, 450.0, 750.0, 1050.0],
    "filter": {"pksz": "flat"},
    "sims": {"n_rdn0": 16, "n_cov": 100, "n_transfer": 0, "n_n1": 0, "n_rdn0_cov": 2},
    "transfer": {"enabled": False},
    "covariance": {"signal": "none"},
}


@pytest.mark.slow
def test_per_realisation_rdn0_removes_the_n0_fluctuations_from_the_covariance(sky, tmp_path):
    """The same 100 signal-free covariance simulations (same seeds) debiased with the common
    MCN0 and with each one's semi-analytic RDN0: the latter scatter less, above all in their
    sum over bins (the N0 fluctuation is common to all bins), and are less correlated
    between bins; the raw spectra follow the per-realisation N0 with unit slope (the
    fluctuation RDN0 removes is the one the spectra carry). The Monte-Carlo per-realisation
    RDN0 (2 pairs each: noisy, but unbiased) leaves a mean consistent with zero."""
    out = tmp_path / "o"
    res = {n0: run_measurement(sky, sky / "mask.fits", out, _cfg(NARROW, covariance={"n0": n0}))
           for n0 in ("mcn0", "semi_analytic", "monte_carlo")}
    w4 = res["mcn0"]["measurement"]["w4"]
    a = res["mcn0"]["arrays"]["cov_sims_debiased"]
    b = res["semi_analytic"]["arrays"]["cov_sims_debiased"]
    raw = res["semi_analytic"]["arrays"]["cov_sims_raw"] / w4
    n0 = res["semi_analytic"]["arrays"]["cov_rdn0_sims"] / w4
    nb = a.shape[1]
    var_ratio = b.var(axis=0, ddof=1) / a.var(axis=0, ddof=1)
    scale = a.std(axis=0, ddof=1)
    sum_ratio = (b / scale).sum(axis=1).var(ddof=1) / (a / scale).sum(axis=1).var(ddof=1)
    off = np.triu_indices(nb, 1)
    corr_a = np.corrcoef(a, rowvar=False)[off].mean()
    corr_b = np.corrcoef(b, rowvar=False)[off].mean()
    dev = n0 - n0.mean(axis=0)
    slope = np.sum((raw - raw.mean(axis=0)) * dev, axis=0) / np.sum(dev**2, axis=0)
    info = dict(var_ratio=var_ratio, sum_ratio=sum_ratio, corr=(corr_a, corr_b), slope=slope)
    assert np.mean(var_ratio) < 0.9 and np.all(var_ratio < 1.05), info
    assert sum_ratio < 0.8, info
    assert corr_a - corr_b > 0.08, info
    assert 0.6 < np.mean(slope) < 1.4, info
    c = res["monte_carlo"]["arrays"]["cov_sims_debiased"]
    z = c.mean(axis=0) / (c.std(axis=0, ddof=1) / np.sqrt(len(c)))
    assert np.all(np.abs(z) < 4), z


def test_monte_carlo_and_semi_analytic_per_realisation_rdn0_agree(sky):
    """Two covariance simulations, each also drawn with 20% more signal power (same seeds):
    the Monte-Carlo RDN0 (16 pairs) agrees with the semi-analytic one within its scatter
    and the semi-analytic route's accuracy (≲ 10% here), and both follow the realisation:
    the hotter sky's RDN0 is higher by the same amount in both (the common MCN0 would not
    move at all)."""
    cfg = {
        "lmin": 2000,
        "lmax": 3500,
        "L_edges": [150.0, 250.0, 350.0, 450.0, 550.0],
        "filter": {"pksz": "flat"},
        "sims": {"n_rdn0": 4, "n_cov": 30, "n_rdn0_cov": 16},
    }
    st = prepare(sky, sky / "mask.fits", _cfg(cfg, covariance={"n0": "semi_analytic"}))
    sa = covariance_n0_task(st)
    st.cfg = dataclasses.replace(st.cfg, covariance=dataclasses.replace(st.cfg.covariance, n0="monte_carlo"))
    mc = covariance_n0_task(st)
    cov = st.sims.with_ksz("cov", None, None)
    sp = st.spectra
    hot = GaussianSimSet(
        "cov", cov.geometry, cov.mask, SplitSpectra(sp.variants, 1.2 * sp.signal, sp.noise, sp.lmax),
        cov.seed, cov.n_cal, cov.window, cov.mode_mask, transfer_v=cov.transfer_v,
    )
    p = st.pair
    for c in (0, 1):
        got = {}
        for name, sims in (("normal", cov), ("hot", hot)):
            maps = sims.splits(c)
            x = p.filter(maps, "sim")
            got[name] = (sa(p, maps, x, c)["rdn0_cross"], mc(p, maps, x, c)["rdn0_cross_pairs"])
            s, pairs = got[name]
            err = pairs.std(axis=0, ddof=1) / np.sqrt(len(pairs))
            assert np.all(np.abs(pairs.mean(axis=0) - s) < 4 * err + 0.1 * s), (c, name, s, pairs, err)
        d_sa = got["hot"][0] - got["normal"][0]
        d_pairs = got["hot"][1] - got["normal"][1]  # the same pairs: their noise largely cancels
        d_mc = d_pairs.mean(axis=0)
        d_err = d_pairs.std(axis=0, ddof=1) / np.sqrt(len(d_pairs))
        assert np.all(d_mc > 10 * d_err) and np.all(d_sa > 0.2 * got["normal"][0]), (d_mc, d_err, d_sa)
        assert np.all(np.abs(d_mc - d_sa) < 4 * d_err + 0.12 * d_sa), (c, d_mc, d_sa, d_err)


def test_data_power_smoothing_keeps_a_steep_spectrum():
    """Maps whose 2D power is exactly a steep damping-tail model: smoothing the ratio to
    the model returns the model itself, smoothing the power raises it (the curvature of
    the kernel over a steep spectrum) — the bias the semi-analytic RDN0 avoids."""
    from ksztri_infer.flatsky import FlatSkyGeometry, spectrum_to_grid
    from ksztri_infer.measure.semianalytic import data_power_2d

    g = FlatSkyGeometry((128, 128), 2.0)
    ell = np.arange(8000.0)
    model = 1e-3 * np.exp(-((ell / 1000.0) ** 2))  # steep over ℓ 2000–4000
    amp = np.sqrt(spectrum_to_grid(model, g.lmap) * g.area)
    phase = np.exp(2j * np.pi * np.random.default_rng(0).random(g.hshape))
    splits = {"mv": [amp * phase] * 4}  # identical splits: cross power = the model exactly
    band = (g.lmap > 2000) & (g.lmap < 4000)
    ratio = data_power_2d(g, splits, "mv", "mv", 1.0, True, 2.0, model=model)
    plain = data_power_2d(g, splits, "mv", "mv", 1.0, True, 2.0)
    grid = spectrum_to_grid(model, g.lmap)
    np.testing.assert_allclose(ratio[band], grid[band], rtol=1e-10)
    assert np.median(plain[band] / grid[band]) > 1.05
