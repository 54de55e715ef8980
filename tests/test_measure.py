"""ksztri measure on synthetic Gaussian skies: nulls, injection, robustness, resume, errors."""

import json
import subprocess
import sys

import numpy as np
import pytest
from measure_helpers import make_ilc_dir, merged_config, noise_cl, signal_cl
from scipy import stats

from ksztri_infer.measure.pipeline import prepare, run_measurement
from ksztri_infer.measure.simsets import GaussianSimSet, SplitSpectra
from ksztri_infer.theory.filters import filter_pksz

# L ≥ 150: on this 6.7° patch lower bins hold too few modes for a 30-simulation covariance
BASE = {
    "lmin": 2000,
    "lmax": 3500,
    "L_edges": [150.0, 250.0, 350.0, 450.0, 550.0],
    "filter": {"pksz": "flat"},
    "sims": {"n_rdn0": 16, "n_cov": 30, "n_transfer": 4, "n_n1": 0},
}


def _cfg(**over):
    return merged_config(BASE, **over)


def _chi2_pte(m):
    c = np.array(m["clkk"])
    cov = np.array(m["cov"])
    n, nb = m["n_sims"], c.size
    hartlap = (n - nb - 2) / (n - 1)
    chi2 = hartlap * c @ np.linalg.solve(cov, c)
    return chi2, stats.chi2.sf(chi2, nb)


@pytest.fixture(scope="module")
def gauss_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("ilc_gauss")
    make_ilc_dir(root, seed=11)
    return root


@pytest.mark.parametrize("cross_only", [True, False])
def test_gaussian_sky_is_consistent_with_zero(gauss_dir, tmp_path, cross_only):
    res = run_measurement(gauss_dir, gauss_dir / "mask.fits", tmp_path, _cfg(cross_only=cross_only))
    m = res["measurement"]
    chi2, pte = _chi2_pte(m)
    assert pte > 0.01, (chi2, m["clkk"], m["clkk_err"])
    # the bias terms are far above the debiased spectrum: the test is not trivially passed
    assert np.all(np.abs(np.array(m["rdn0"])) > 2 * np.array(m["clkk_err"]) * m["w4"])
    # the semi-analytic RDN0 agrees with the Monte-Carlo one within the MC scatter
    rd = np.array(m["rdn0"])
    sa = np.array(m["rdn0_semi_analytic"])
    sims = res["arrays"]["rdn0_sims"]
    err = sims.std(axis=0, ddof=1) / np.sqrt(len(sims))
    assert np.all(np.abs(rd - sa) < 4 * err + 0.05 * np.abs(sa)), (rd, sa, err)


def test_measurement_json_keys_and_resume(gauss_dir, tmp_path, monkeypatch):
    cfg = _cfg(sims={"n_rdn0": 6, "n_cov": 10, "n_transfer": 2, "n_n1": 0})
    out = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "ksztri_infer.cli",
            "measure",
            "--maps",
            str(gauss_dir),
            "--out",
            str(out),
            "--config",
            str(_write_yaml(tmp_path, cfg)),
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "measurement.json").read_text())
    for key in (
        "L_edges",
        "L_centers",
        "clkk",
        "clkk_err",
        "cov",
        "clkk_raw",
        "meanfield_correction",
        "rdn0",
        "mcn0",
        "n1",
        "w4",
        "transfer",
        "estimator",
        "legs",
        "cross_only",
        "n_sims",
        "config",
        "version",
        "convention",
        "fingerprint",
    ):
        assert key in m, key
    assert m["convention"] == "unit" and m["n_sims"] == 10
    for png in ("clkk.png", "rdn0_mcn0.png", "meanfield.png", "bias_budget.png"):
        assert (out / png).stat().st_size > 1000
    # kill mid-run: a simulation that fails after 3 finished ones; the rerun redoes only the rest
    from ksztri_infer.measure import terms

    out2 = tmp_path / "out2"
    calls = []
    orig = terms.SimTerms.__call__

    def dying(self, idx):
        if idx == 3:
            raise KeyboardInterrupt("killed")
        calls.append(idx)
        return orig(self, idx)

    monkeypatch.setattr(terms.SimTerms, "__call__", dying)
    with pytest.raises(KeyboardInterrupt):
        run_measurement(gauss_dir, gauss_dir / "mask.fits", out2, cfg)
    monkeypatch.setattr(terms.SimTerms, "__call__", orig)
    done = sorted(p.name for p in (out2 / "cache").glob("sims-*/0*.npz"))
    assert done == ["000000.npz", "000001.npz", "000002.npz"]
    computed = []

    def counting(self, idx):
        if not self.cache.has(idx):
            computed.append(idx)
        return orig(self, idx)

    monkeypatch.setattr(terms.SimTerms, "__call__", counting)
    again = run_measurement(gauss_dir, gauss_dir / "mask.fits", out2, cfg)["measurement"]
    assert computed == [3, 4, 5]
    np.testing.assert_allclose(again["clkk"], m["clkk"], rtol=1e-10)
    np.testing.assert_allclose(again["cov"], m["cov"], rtol=1e-10)
    # a changed config gets a new cache folder, never the stale one
    run_measurement(
        gauss_dir,
        gauss_dir / "mask.fits",
        out2,
        _cfg(sims={"n_rdn0": 6, "n_cov": 10, "n_transfer": 2, "n_n1": 0, "seed": 5}),
    )
    assert len(list((out2 / "cache").glob("sims-*"))) == 2


def _write_yaml(tmp_path, cfg):
    import yaml

    p = tmp_path / "measure.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


@pytest.mark.slow
def test_process_executor_matches_serial(gauss_dir, tmp_path):
    cfg = _cfg(sims={"n_rdn0": 4, "n_cov": 8, "n_transfer": 2, "n_n1": 0}, L_edges=[150.0, 300.0, 450.0])
    a = run_measurement(gauss_dir, gauss_dir / "mask.fits", tmp_path / "a", cfg)["measurement"]
    cfg["executor"] = {"kind": "processes", "processes": 2}
    b = run_measurement(gauss_dir, gauss_dir / "mask.fits", tmp_path / "b", cfg)["measurement"]
    np.testing.assert_allclose(b["clkk"], a["clkk"], rtol=1e-9)
    np.testing.assert_allclose(b["cov"], a["cov"], rtol=1e-9)


def _scaled_sims(setup, sig_scale=1.0, noise_scale=1.0):
    sp = setup.spectra
    scaled = SplitSpectra(sp.variants, sp.signal * sig_scale, [n * noise_scale for n in sp.noise], sp.lmax)
    s = setup.sims
    return GaussianSimSet(
        "gauss", s.geometry, s.mask, scaled, s.seed, s.n_cal, s.window, s.mode_mask, transfer_v=s.transfer_v
    )


@pytest.mark.slow
def test_rdn0_corrects_wrong_signal_power_and_cross_split_ignores_wrong_noise(tmp_path):
    """The paper's two robustness claims. On each sky the measurement is repeated with
    mis-tuned simulations (same seeds) and the change of C_L^KK is compared with σ:
    5% too much signal power leaves the RDN0-debiased spectrum unchanged (second order)
    but lowers the MCN0-debiased one by ~2·5% of N0; 20% too much noise leaves the
    cross-split spectrum unchanged but lowers the coadd one."""
    cfg = _cfg(
        sims={"n_rdn0": 8, "n_cov": 12, "n_transfer": 0, "n_n1": 0},
        transfer={"enabled": False},
        L_edges=[150.0, 300.0, 450.0, 600.0],
    )
    shift = {k: [] for k in ("rdn0", "mcn0", "x_noise", "a_noise")}

    def run(root, out, c, scale=None):
        st = prepare(root, root / "mask.fits", c)
        if scale is not None:
            st.sims = _scaled_sims(st, *scale)
        m = run_measurement(root, root / "mask.fits", out, c, setup=st)["measurement"]
        mc = (np.array(m["clkk_raw"]) - np.array(m["mcn0"])) / m["w4"]
        return np.array(m["clkk"]), mc, np.array(m["clkk_err"])

    for seed in range(3):
        root = tmp_path / f"sky{seed}"
        make_ilc_dir(root, seed=100 + seed, noise_uk=5.0)
        rd0, mc0, err = run(root, tmp_path / f"o{seed}", cfg)
        rd1, mc1, _ = run(root, tmp_path / f"o{seed}", cfg, (1.05, 1.0))
        shift["rdn0"].append((rd1 - rd0) / err)
        shift["mcn0"].append((mc1 - mc0) / err)
        root2 = tmp_path / f"nsky{seed}"
        make_ilc_dir(root2, seed=200 + seed, noise_uk=40.0)
        for co, key in ((True, "x_noise"), (False, "a_noise")):
            c2 = _cfg(**{**cfg, "cross_only": co, "rdn0": {"use": "mcn0"}})
            a0, _, err = run(root2, tmp_path / f"n{seed}{co}", c2)
            a1, _, _ = run(root2, tmp_path / f"n{seed}{co}", c2, (1.0, 1.2))
            shift[key].append((a1 - a0) / err)
    mean = {k: float(np.mean(v)) for k, v in shift.items()}
    worst = {k: float(np.max(np.abs(v))) for k, v in shift.items()}
    assert worst["rdn0"] < 0.3, (mean, worst)
    assert mean["mcn0"] < -0.3 and mean["mcn0"] < -3 * abs(mean["rdn0"]), (mean, worst)
    assert worst["x_noise"] < 0.3, (mean, worst)
    assert mean["a_noise"] < -0.3 and mean["a_noise"] < -3 * abs(mean["x_noise"]), (mean, worst)


@pytest.mark.slow
def test_injected_patchy_ksz_is_recovered(tmp_path):
    """Skies carrying g·sqrt(1+τ) with known C^ττ: the amplitude fitted over 10 skies is 1.

    The filter assumes C^pkSZ = D_l 1 μK² (flat); the skies carry D_l = 30 μK², so the
    unit-response K̂ is 30 τ and the expected C_L^KK is 30² C^ττ_L (docs/measurement.md).
    """
    cfg = _cfg(
        sims={"n_rdn0": 8, "n_cov": 16, "n_transfer": 4, "n_n1": 0}, L_edges=[150.0, 300.0, 450.0, 600.0]
    )
    ell = np.arange(9001.0)
    boost = 30.0
    cl_pksz = filter_pksz("flat", 9000) * boost  # a kSZ-dominated test sky
    amp = 1.0e-6  # rms τ ≈ 0.2 on L < 700
    cl_tt = np.where((ell > 0) & (ell < 700), amp, 0.0)
    fits = []
    for seed in range(10):
        root = tmp_path / f"k{seed}"
        make_ilc_dir(root, seed=300 + seed, noise_uk=5.0, cl_sig=0.02 * signal_cl(), tau=(cl_pksz, cl_tt))
        # each sky its own simulations: with shared seeds the bias terms’ MC error is common to all skies
        cfg["sims"]["seed"] = seed
        m = run_measurement(root, root / "mask.fits", tmp_path / f"ko{seed}", cfg)["measurement"]
        c, cov = np.array(m["clkk"]), np.array(m["cov"])
        t = np.full(c.size, amp * boost**2)
        icov = np.linalg.inv(cov) * (16 - c.size - 2) / 15
        fits.append((t @ icov @ c / (t @ icov @ t), 1 / np.sqrt(t @ icov @ t)))
    a = np.array(fits)
    mean, err = a[:, 0].mean(), a[:, 0].std(ddof=1) / np.sqrt(len(a))
    assert abs(mean - 1.0) < 3 * err, (mean, err, a)
    assert mean / err > 3  # the injection is detected by the ten skies together


def test_bad_inputs_fail_before_work(tmp_path, gauss_dir, capsys):
    import shutil

    from ksztri_infer.cli import main
    from ksztri_infer.flatsky import FlatSkyGeometry, write_map

    def fails(maps, match, cfg=None, mask=None):
        out = tmp_path / "never"
        argv = ["measure", "--maps", str(maps), "--out", str(out), "--quiet"]
        if cfg is not None:
            argv += ["--config", str(_write_yaml(tmp_path, cfg))]
        if mask is not None:
            argv += ["--mask", str(mask)]
        capsys.readouterr()
        rc = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2
        assert len(err) == 1 and match.lower() in err[0].lower(), (match, err)
        assert not out.exists()

    def copy():
        d = tmp_path / f"c{len(list(tmp_path.iterdir()))}"
        shutil.copytree(gauss_dir, d)
        return d

    d = copy()
    (d / "mv" / "ilc_split2.fits").unlink()
    fails(d, "missing split")
    fails(gauss_dir, "variant", cfg=_cfg(legs=["mv", "tsz_cib_nulled", "mv", "mv"]))
    d = copy()
    write_map(d / "mv" / "ilc_split1.fits", np.zeros((100, 100)), FlatSkyGeometry((100, 100), 2.0))
    fails(d, "geometry")
    d = copy()
    from astropy.io import fits

    from ksztri_infer.flatsky import read_map

    g, mp = read_map(d / "mv" / "ilc_split0.fits")
    with fits.open(d / "mv" / "ilc_split0.fits", mode="update") as hdul:
        hdul[0].data[3, 4] = np.nan
    fails(d, "NaN")
    d = copy()
    write_map(d / "mask.fits", np.zeros(g.shape), g)
    fails(d, "zero everywhere")
    fails(gauss_dir, "n_cov", cfg=_cfg(sims={"n_cov": 5}))
    fails(gauss_dir, "unknown", cfg={"nonsense": 1})
    fails(gauss_dir, "sims.noise_model",
          cfg=_cfg(sims={"noise_model": "inhomogeneous", "noise_files": "n/{variant}/{sim}_{split}.fits"}))
    fails(gauss_dir, "sims.noise_model", cfg=_cfg(sims={"noise_model": "patchy"}))


def test_bad_input_messages(tmp_path, gauss_dir, capsys):
    from ksztri_infer.cli import main

    rc = main(
        [
            "measure",
            "--maps",
            str(gauss_dir),
            "--out",
            str(tmp_path / "o"),
            "--config",
            str(_write_yaml(tmp_path, _cfg(sims={"n_cov": 5}))),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "sims.n_cov" in err[0]


@pytest.mark.slow
def test_lensing_hardening_and_mc_n1_remove_the_lensing_bias(tmp_path):
    """Lensed minus unlensed skies (same unlensed CMB and noise), the paper's L range
    (20–300 here) and filter (ℓ 3000–4000): the lensing bias of C_L^KK for plain K,
    lensing-hardened K, and hardened K with MC-N1 subtracted. The plain bias matches the
    first-order term M_Kφ² C^φφ (the hardening's response matrix) plus a small N1; the
    hardened one is several times smaller (scripts/validate_lensing_hardening.py measures
    the ratio on 32 larger skies, docs/measurement.md)."""
    from ksztri_infer.sky.cmb import cmb_spectra

    cs = cmb_spectra()
    n = 9001
    unl, pp, lensed = (np.array(a[:n]) for a in (cs.tt_unlensed, cs.pp, cs.tt_lensed))
    cfg = _cfg(
        lmin=3000,
        lmax=4000,
        L_edges=[20.0, 90.0, 160.0, 230.0, 300.0],
        sims={"n_rdn0": 8, "n_cov": 16, "n_transfer": 0, "n_n1": 8},
        transfer={"enabled": False},
    )
    bias = {"plain": [], "hardened": [], "hardened_n1": [], "primary": []}
    for seed in range(6):
        got = {}
        for on in (True, False):
            root = tmp_path / f"l{seed}{on}"
            make_ilc_dir(
                root,
                seed=600 + seed,
                noise_uk=5.0,
                cl_sig=lensed if on else unl,
                lensing=(unl, pp),
                lensing_on=on,
                shape=(300, 300),
            )
            for h in ("none", "lensing"):
                c = _cfg(**{**cfg, "hardening": h})
                m = run_measurement(root, root / "mask.fits", tmp_path / f"o{seed}{on}{h}", c)["measurement"]
                clkk = np.array(m["clkk"])
                n1 = 0.0 if m["n1"] is None else np.array(m["n1"]) / m["w4"] / np.array(m["transfer"])
                got[(on, h)] = (clkk + n1, clkk, np.array(m["clkk_err"]))
                if seed == 0 and on and h == "lensing":
                    st = prepare(root, root / "mask.fits", c)
                    est = st.pair.est["ab"]
                    cpp = np.interp(est.work.lmap, np.arange(pp.size), pp)
                    primary = st.pair.binner.bin(est.response_matrix[0, 1] ** 2 * cpp)
        err = got[(True, "none")][2]
        bias["plain"].append((got[(True, "none")][0] - got[(False, "none")][0]) / err)
        bias["hardened"].append((got[(True, "lensing")][0] - got[(False, "lensing")][0]) / err)
        bias["hardened_n1"].append((got[(True, "lensing")][1] - got[(False, "lensing")][0]) / err)
        bias["primary"].append(primary / err)
    total = {k: float(np.mean(np.sum(v, axis=1))) for k, v in bias.items()}  # Σ_L bias/σ, mean over skies
    sem = {k: float(np.std(np.sum(v, axis=1), ddof=1) / np.sqrt(len(v))) for k, v in bias.items()}
    print("lensing bias Σ_L/σ:", {k: f"{total[k]:.2f}±{sem[k]:.2f}" for k in total})
    assert total["plain"] > 5 * sem["plain"], (total, sem)  # a detected lensing bias
    # ... that is the first-order lensing term plus a small positive N1
    off = abs(total["plain"] - 1.1 * total["primary"])
    assert off < 0.2 * total["primary"] + 2.5 * sem["plain"], (total, sem)
    # hardening alone: the bias at least halved (≈ 4× on many skies: the hardened N1 remains)
    assert total["hardened"] < 0.5 * total["plain"], (total, sem)
    # MC-N1 (subtracted from the lensed sky only: MC-N1 does not depend on the data, and the
    # unlensed sky has no lensing N1) takes out what hardening leaves: consistent with ≥ 10×
    assert abs(total["hardened_n1"]) < total["plain"] / 10 + 2.5 * sem["hardened_n1"], (total, sem)
    assert total["hardened"] - total["hardened_n1"] > 0  # the subtracted N1 is positive


def test_noise_files_and_theory_simulations(tmp_path, gauss_dir):
    """User noise simulations ({sim}, {split}, {variant}) replace the Gaussian noise draws;
    'theory' simulations take their spectra from ilc_spectra.npz; missing files fail early."""
    from ksztri_infer.flatsky import FlatSkyGeometry, gaussian_harm, write_map
    from ksztri_infer.seeding import stream

    g = FlatSkyGeometry((200, 200), 2.0)
    nl = noise_cl(20.0)
    cfg = _cfg(
        sims={"n_rdn0": 4, "n_cov": 8, "n_transfer": 0, "n_n1": 0},
        transfer={"enabled": False},
        L_edges=[150.0, 300.0, 450.0],
    )
    need = 4 + 1 + 8  # mean-field/RDN0 simulations 0 … n_rdn0, then the covariance's
    tmpl = str(tmp_path / "noise" / "{variant}" / "sim{sim:03d}_split{split}.fits")
    for sim in range(need):
        for k in range(4):
            p = tmp_path / "noise" / "mv" / f"sim{sim:03d}_split{k}.fits"
            p.parent.mkdir(parents=True, exist_ok=True)
            write_map(p, g.harm2map(gaussian_harm(g, nl, stream(9, "nsim", sim, k))), g)
    c = _cfg(**{**cfg, "sims": {**cfg["sims"], "noise_files": tmpl}})
    m = run_measurement(gauss_dir, gauss_dir / "mask.fits", tmp_path / "o", c)["measurement"]
    gauss = run_measurement(gauss_dir, gauss_dir / "mask.fits", tmp_path / "o2", cfg)["measurement"]
    # the noise files hold the data's noise model: the same MCN0 within the MC scatter, not the same numbers
    assert not np.allclose(m["mcn0"], gauss["mcn0"], rtol=1e-6)
    np.testing.assert_allclose(m["mcn0"], gauss["mcn0"], rtol=0.25)
    (tmp_path / "noise" / "mv" / f"sim{need - 1:03d}_split3.fits").unlink()
    with pytest.raises(ValueError, match=f"sim{need - 1:03d}_split3"):
        prepare(gauss_dir, gauss_dir / "mask.fits", c)
    # theory simulations need the per-split spectra of `ksztri ilc`
    with pytest.raises(ValueError, match="cl_tot_split_mv"):
        prepare(
            gauss_dir, gauss_dir / "mask.fits", _cfg(**{**cfg, "sims": {**cfg["sims"], "kind": "theory"}})
        )
    d = tmp_path / "ilc_theory"
    import shutil

    shutil.copytree(gauss_dir, d)
    with np.load(d / "ilc_spectra.npz") as z:
        arrays = dict(z)
    arrays["cl_tot_split_mv"] = signal_cl() + nl
    arrays["noise_split_mv"] = nl
    np.savez(d / "ilc_spectra.npz", **arrays)
    st = prepare(d, d / "mask.fits", _cfg(**{**cfg, "sims": {**cfg["sims"], "kind": "theory"}}))
    np.testing.assert_allclose(st.spectra.signal[0, 0][100:6000], signal_cl()[100:6000])
    np.testing.assert_allclose(st.spectra.noise[2][0, 0][100:6000], nl[100:6000])


def test_maps_masked_auto_follows_ilc_json(tmp_path, gauss_dir):
    import json as _json
    import shutil

    from ksztri_infer.measure.preparation import _maps_masked

    d = tmp_path / "c"
    shutil.copytree(gauss_dir, d)
    st = prepare(d, d / "mask.fits", _cfg())
    assert _maps_masked("auto", d, st.w2)  # no ilc.json: taken as masked
    (d / "ilc.json").write_text(_json.dumps({"w2": st.w2}))
    assert _maps_masked("auto", d, st.w2)
    (d / "ilc.json").write_text(_json.dumps({"w2": 1.0}))
    assert not _maps_masked("auto", d, st.w2)  # ksztri ilc ran without a mask
    (d / "ilc.json").write_text(_json.dumps({"w2": 0.5 * st.w2}))
    with pytest.raises(ValueError, match="another mask"):
        prepare(d, d / "mask.fits", _cfg())
    assert _maps_masked(True, d, st.w2) and not _maps_masked(False, d, st.w2)


def test_transfer_is_one_without_a_mask_and_carries_no_noise_term(gauss_dir, tmp_path):
    """The injections' cross-spectrum of two independent g's recovers the unit response
    (T_L = 1 without a mask, within the τ cosmic variance); the auto-spectrum of one ΔK
    would be biased high by its g-noise × τ term."""
    from ksztri_infer.measure.cache import ResultCache
    from ksztri_infer.measure.preparation import binned_spectrum, flat_tautau
    from ksztri_infer.measure.terms import TransferInjection

    st = prepare(gauss_dir, gauss_dir / "mask.fits", _cfg())
    cl, _ = flat_tautau(st)
    ones = np.ones_like(st.data.mask)
    task = TransferInjection(
        st.pair, st.data.geometry, ones, st.cl_pksz, cl, 0, ResultCache(tmp_path, "t", {})
    )
    cross, auto = [], []
    for i in range(12):
        task(i)
        cross.append(task.cache.load(i)["response"])
        dk, dl = task._delta_k(i, "g")
        auto.append(st.pair.auto(dk, dl))
    inj = binned_spectrum(st.pair, cl)
    t_cross = np.array(cross) / inj
    t_auto = np.array(auto) / inj
    err = t_cross.std(axis=0, ddof=1) / np.sqrt(len(t_cross))
    assert np.all(np.abs(t_cross.mean(axis=0) - 1) < 4 * err + 0.02), (t_cross.mean(axis=0), err)
    assert np.mean(t_auto) > np.mean(t_cross) + 0.05  # the noise term the cross removes


def _stripes_hits(g):
    """Depth varying as 1 + 0.8 cos along y, 4 periods across the patch (L ≈ 216 here)."""
    y = np.arange(g.shape[0])[:, None] * np.ones(g.shape[1])[None, :]
    return 1 + 0.8 * np.cos(2 * np.pi * 4 * y / g.shape[0])


@pytest.mark.slow
def test_inhomogeneous_noise_simulations(tmp_path):
    """Noise 1/sqrt(hits)-modulated: the rms map from the split differences recovers the
    depth pattern; with the coadd ('auto') estimator, isotropic-noise simulations leave
    the noise mean field in C_L^KK (χ² far off) while inhomogeneous ones remove it; the
    cross-split estimator has no noise mean field either way."""
    root = tmp_path / "ilc"
    make_ilc_dir(root, seed=5, noise_uk=60.0, hits=_stripes_hits)
    sims = {"n_rdn0": 16, "n_cov": 30, "n_transfer": 0, "n_n1": 0, "noise_fwhm_arcmin": 20.0}
    cfg = _cfg(sims=sims, transfer={"enabled": False})
    st = prepare(root, root / "mask.fits", _cfg(**{**cfg, "sims": {**sims, "noise_model": "inhomogeneous"}}))
    r2 = st.sims.noise_rms["mv"] ** 2
    g, w = st.data.geometry, st.data.mask
    true = 1 / _stripes_hits(g)
    true /= np.sum(w**2 * true) / np.sum(w**2)
    inside = w > 0.9
    for i in range(4):
        assert np.sum(w**2 * r2[i]) / np.sum(w**2) == pytest.approx(1.0, rel=1e-6)
        assert np.corrcoef(r2[i][inside], true[inside])[0, 1] > 0.8
    got = {}
    for model in ("isotropic", "inhomogeneous"):
        for cross in (False, True):
            c = _cfg(**{**cfg, "cross_only": cross, "sims": {**sims, "noise_model": model}})
            m = run_measurement(root, root / "mask.fits", tmp_path / f"{model}{cross}", c)["measurement"]
            got[(model, cross)] = _chi2_pte(m)[1]
    assert got[("isotropic", False)] < 1e-6, got
    assert got[("inhomogeneous", False)] > 0.01, got
    assert got[("isotropic", True)] > 0.01 and got[("inhomogeneous", True)] > 0.01, got


def _fake_result(scale=1.0):
    """A small measurement result (the keys the writer and the plots read)."""
    v = [scale * x for x in (1.0, -2.0, 3.0)]
    m = {"L_centers": [100.0, 200.0, 300.0], "clkk": v, "clkk_err": [1.0, 1.0, 1.0], "convention": "unit",
         "estimator": "K", "legs": ["mv"] * 4, "cross_only": True, "rdn0": [5.0] * 3,
         "rdn0_semi_analytic": [5.1] * 3, "mcn0": [4.9] * 3, "clkk_raw": [6.0] * 3,
         "meanfield_correction": [0.1] * 3, "w4": 0.5, "transfer": [1.0] * 3, "n1": None}
    return {"measurement": m, "arrays": {"cov_sims_debiased": np.ones((4, 3)) * scale}}


def test_results_appear_all_at_once_or_not_at_all(tmp_path, monkeypatch):
    """An exception while writing the results (here: the last file, measurement.json)
    leaves no result file and no temporary folder; the cache stays. Over a complete
    earlier result, a failed write leaves that result as it was; a failure between the
    moves leaves no measurement.json (the folder does not claim to be complete)."""
    import os

    from ksztri_infer.measure import output

    out = tmp_path / "out"
    (out / "cache" / "sims-0123").mkdir(parents=True)

    def broken(*a, **k):
        raise OSError("disk full")

    with monkeypatch.context() as mp:
        mp.setattr(output, "write_json", broken)
        with pytest.raises(OSError, match="disk full"):
            output.write_measurement(out, _fake_result(), plots=True)
    assert sorted(p.name for p in out.iterdir()) == ["cache"]
    assert (out / "cache" / "sims-0123").is_dir()

    written = output.write_measurement(out, _fake_result(), plots=True)
    assert written[-1] == "measurement.json" and len(written) == 6
    first = {n: (out / n).read_bytes() for n in written}
    with monkeypatch.context() as mp:
        mp.setattr(output, "write_json", broken)
        with pytest.raises(OSError):
            output.write_measurement(out, _fake_result(2.0), plots=True)
    assert {n: (out / n).read_bytes() for n in written} == first
    assert sorted(p.name for p in out.iterdir()) == sorted(["cache", *written])

    real_replace, calls = os.replace, []

    def dying_replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed")
        return real_replace(src, dst)

    with monkeypatch.context() as mp:
        mp.setattr(output.os, "replace", dying_replace)
        with pytest.raises(KeyboardInterrupt):
            output.write_measurement(out, _fake_result(3.0), plots=False)
    assert not (out / "measurement.json").exists()
    assert not any(p.name.startswith(".") for p in out.iterdir())
    # a complete rewrite without plots removes the earlier run's plots
    output.write_measurement(out, _fake_result(3.0), plots=False)
    assert sorted(p.name for p in out.iterdir()) == ["cache", "measurement.json", "measurement_sims.npz"]
    assert json.loads((out / "measurement.json").read_text())["clkk"] == [3.0, -6.0, 9.0]


def test_list_and_prune_cache(gauss_dir, tmp_path, capsys, monkeypatch):
    """--list-cache: one line per entry (term, hash, size, results, whether the config uses
    it, from the record of the config's last run: no maps read); --prune-cache removes the
    entries of other configs and keeps the current one's, which then resumes without
    recomputing; a config never run needs --maps to find its entries."""
    from ksztri_infer.cli import main
    from ksztri_infer.measure import terms
    from ksztri_infer.measure.cache import list_entries

    small = {"n_rdn0": 4, "n_cov": 8, "n_transfer": 0, "n_n1": 0}
    cfg_a = _cfg(sims=small, L_edges=[150.0, 300.0, 450.0], transfer={"enabled": False})
    cfg_b = merged_config(cfg_a, sims={**small, "seed": 5})
    cfg_c = merged_config(cfg_a, sims={**small, "n_cov": 9})  # never run; the same cache keys as a
    out = tmp_path / "out"
    m_a = run_measurement(gauss_dir, gauss_dir / "mask.fits", out, cfg_a)["measurement"]
    run_measurement(gauss_dir, gauss_dir / "mask.fits", out, cfg_b)
    entries = list_entries(out / "cache")
    assert sorted(e.term for e in entries) == ["covariance", "covariance", "sims", "sims"]

    def cli(cfg, *flags, maps=False):
        path = tmp_path / "c.yaml"
        import yaml

        path.write_text(yaml.safe_dump(cfg))
        argv = ["measure", "--out", str(out), "--config", str(path), *flags]
        capsys.readouterr()
        rc = main(argv + (["--maps", str(gauss_dir)] if maps else []))
        got = capsys.readouterr()
        return rc, got.out.strip().splitlines(), got.err.strip().splitlines()

    rc, lines, _ = cli(cfg_a, "--list-cache")
    assert rc == 0 and len(lines) == 4
    used = {line.split()[1] for line in lines if line.endswith("in use")}
    assert len(used) == 2 and sum(line.endswith("unused") for line in lines) == 2
    assert all(line.split()[0] in ("sims", "covariance") for line in lines)
    rc, lines, _ = cli(cfg_c, "--list-cache")
    assert rc == 0 and len(lines) == 4 and all(line.endswith("unknown") for line in lines)
    rc, _, err = cli(cfg_c, "--prune-cache")  # no record, no maps: refused, nothing removed
    assert rc == 2 and len(err) == 1 and "--maps" in err[0]
    assert len(list_entries(out / "cache")) == 4
    rc, lines, _ = cli(cfg_a, "--prune-cache")
    assert rc == 0 and len(lines) == 3 and lines[-1].startswith("2 unused cache entries removed")
    assert {e.hash for e in list_entries(out / "cache")} == used
    # config c from its cache keys (the maps are read): the same entries as a, nothing to remove
    rc, lines, _ = cli(cfg_c, "--prune-cache", maps=True)
    assert rc == 0 and lines == [f"0 unused cache entries removed from {out / 'cache'}"]
    assert {e.hash for e in list_entries(out / "cache")} == used
    computed = []
    orig = terms.SimTerms.__call__

    def counting(self, idx):
        if not self.cache.has(idx):
            computed.append(idx)
        return orig(self, idx)

    monkeypatch.setattr(terms.SimTerms, "__call__", counting)
    again = run_measurement(gauss_dir, gauss_dir / "mask.fits", out, cfg_a)["measurement"]
    assert computed == [] and again["clkk"] == m_a["clkk"] and again["cov"] == m_a["cov"]
    # measuring needs --maps
    rc = main(["measure", "--out", str(tmp_path / "o2")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--maps" in err[0] and not (tmp_path / "o2").exists()
