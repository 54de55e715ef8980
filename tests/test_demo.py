"""ksztri demo: the injection's C^KK bookkeeping, the CLI's argument checks, and every
step on a tiny patch (the foreground-template step and its use by the sampling).

(The whole demo runs as `ksztri demo --fast` in .ci/run, outside the unit tests.)
"""

import json

import numpy as np
import pytest
import yaml

from ksztri_infer.demo.injection import injection_files
from ksztri_infer.demo.presets import FG_PRIOR_SIGMA, TAU_RMS
from ksztri_infer.demo.run import run_demo
from ksztri_infer.demo.summary import format_summary
from ksztri_infer.sky.schema import read_cl_file
from ksztri_infer.theory.filters import filter_pksz
from ksztri_infer.theory.templates import fiducial_template


def test_injection_gives_amplitude_times_fiducial(tmp_path):
    over, b = injection_files(tmp_path, 300.0, 8000)
    pk = over["components"]["patchy_ksz"]
    cl_pksz = read_cl_file(pk["cl_file"], "pksz")
    cl_tt = read_cl_file(pk["tautau"]["cl_file"], "tt")
    u2 = filter_pksz("fiducial", 8000)
    # the sky's patchy power is b × the filter's (so K̂ = b τ) ...
    sel = slice(3000, 4001)
    np.testing.assert_allclose(cl_pksz[sel] / u2[sel], b, rtol=1e-12)
    # ... and b² C^ττ is 300 × the fiducial C^KK
    L = np.arange(10, 1000)
    np.testing.assert_allclose(b**2 * cl_tt[L], 300.0 * fiducial_template().at(L.astype(float)), rtol=1e-10)
    # with τ small: rms τ = TAU_RMS
    ell = np.arange(cl_tt.size)
    assert np.sqrt(np.sum((2 * ell + 1) / (4 * np.pi) * cl_tt)) == pytest.approx(TAU_RMS, rel=1e-6)
    # the simulator's rescaling to d3000 leaves the file's spectrum as it is
    assert pk["d3000"] == pytest.approx(cl_pksz[3000] * 3000 * 3001 / (2 * np.pi), rel=1e-12)


def test_summary_and_bad_injection(capsys):
    from ksztri_infer.cli import main

    res = {
        "fast": True,
        "out": "x",
        "elapsed_s": 1.0,
        "L_centers": [10.0],
        "clkk": [1e-3],
        "clkk_err": [2e-3],
        "amplitude_fit": {"value": 3.0, "sigma": 1.0},
        "injection": 0.0,
        "A_kSZ_upper_95": 5.0,
        "converged": True,
        "pksz_power_boost": None,
        "report": "x/report.md",
        "foreground": {"delta_A_kSZ": 1.5, "prior_A_fg": [1.0, 0.5]},
        "amplitude_fit_fg_subtracted": {"value": 1.5, "sigma": 1.0},
    }
    text = format_summary(res)
    assert "A_kSZ < 5.0 at 95%" in text and "3.0 ± 1.0" in text
    assert "ΔA_kSZ = 1.5" in text and "template subtracted) = 1.5 ± 1.0" in text and "N(1, 0.5²)" in text
    # with the chain's Monte-Carlo error the limit is printed to the error's second digit
    res["A_kSZ_upper_95_mc_error"] = 0.0283
    assert "A_kSZ < 5.000 ± 0.028 at 95%" in format_summary(res)
    assert main(["demo", "--injection", "-1", "--out", "never"]) == 2
    assert "--injection" in capsys.readouterr().err


#: a 6°×6° patch at 1.2′, 3 L bins, a handful of simulations, serial measurements (≈ 15 s)
TINY = {
    "sky": {"geometry": {"shape": [300, 300], "res_arcmin": 1.2}, "lmax": 8000,
            "mask": {"apod_arcmin": 25.0}},
    "measure": {"L_edges": [60.0, 140.0, 220.0, 300.0], "executor": {"kind": "serial"},
                "sims": {"n_rdn0": 4, "n_cov": 10, "n_transfer": 2, "n_n1": 2, "n_calibration": 1}},
    "sample": {"walkers": 8, "max_steps": 400},
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo"
    return out, run_demo(out, preset=TINY, quiet=True)


@pytest.mark.slow
def test_tiny_demo_builds_and_uses_the_foreground_template(tiny):
    from ksztri_infer.foregrounds.io import load_foreground_template
    from ksztri_infer.foregrounds.residuals import COMPONENT_NAMES
    from ksztri_infer.inference.templates import read_table
    from ksztri_infer.theory.templates import TemplateGrid

    out, res = tiny
    steps = {name: how for name, how, _ in res["steps"]}
    assert all(how == "ran" for how in steps.values()) and "templates (foreground)" in steps
    npz = out / "templates_foreground" / "foreground.npz"
    for name in ("baseline", "lensing_hardened"):
        m = json.loads((out / f"measure_{name}" / "measurement.json").read_text())
        # the template is for the measurement's own estimator, filter and bins
        t = load_foreground_template(npz, name, expect={"fingerprint": m["fingerprint"]})
        np.testing.assert_allclose(t.L_centers, m["L_centers"], rtol=1e-12)
        np.testing.assert_allclose(t.L_edges, m["L_edges"], rtol=1e-12)
        assert set(t.dclkk) == set(COMPONENT_NAMES) and t.filter["hardening"] == m["hardening"]
        assert t.provenance["seeds"] == [0] and t.provenance["config"]["data"]["sky"] == str(out / "sky")
        assert np.all(np.isfinite(t.dclkk["total"])) and np.all(np.isnan(t.dclkk_err["total"]))
        # the likelihood table: ΔC^KK(total) divided by the measurement's transfer
        L, vals, _ = read_table(out / "templates_foreground" / f"dclkk_{name}.csv", column="clkk")
        np.testing.assert_allclose(L, m["L_centers"], rtol=1e-8)
        np.testing.assert_allclose(vals, t.dclkk["total"] / np.asarray(m["transfer"]), rtol=1e-7)
    # the sampling used it: a foregrounds component with amplitude A_fg ~ N(1, σ²)
    table = str(out / "templates_foreground" / "dclkk_baseline.csv")
    for lik in ("amplitude", "reionization"):
        cfg = yaml.safe_load((out / "configs" / f"likelihood_{lik}.yaml").read_text())
        fg = [c for c in cfg["components"] if c["name"] == "foregrounds"]
        assert fg == [{"name": "foregrounds", "template": {"table": table}, "amplitude": "A_fg"}]
        assert cfg["params"]["A_fg"] == {"gauss": [1.0, FG_PRIOR_SIGMA]}
        summ = json.loads((out / f"chains_{lik}" / "summary.json").read_text())
        assert "A_fg" in summ["params"]
    assert "foregrounds (table, amplitude A_fg)" in (out / "report.md").read_text()
    # the summary: the GLS amplitude less that with the template subtracted, which is the
    # GLS amplitude of the baseline's table against the same kSZ template
    f = res["foreground"]
    assert f["table"] == table and f["prior_A_fg"] == [1.0, FG_PRIOR_SIGMA]
    tk = np.asarray(TemplateGrid.from_npz(out / "templates" / "ksz_grid.npz").eval(10.0, 2.8))
    cov = json.loads((out / "measure_baseline" / "measurement.json").read_text())["cov"]
    ci = np.linalg.inv(np.asarray(cov))
    d = read_table(table, column="clkk")[1]
    assert f["delta_A_kSZ"] == pytest.approx(tk @ ci @ d / (tk @ ci @ tk), rel=1e-8)
    shift = res["amplitude_fit"]["value"] - res["amplitude_fit_fg_subtracted"]["value"]
    assert shift == pytest.approx(f["delta_A_kSZ"], rel=1e-12)
    assert "ΔA_kSZ" in format_summary(res)
    # in AMBER(8, 4) units: the same GLS numbers × f, f the projection of the kSZ template on
    # the AMBER template (whitened least squares), and the chains' summary uses the same f
    from ksztri_infer.theory.amber import amber_clkk_binned

    au = res["amber_units"]
    ta = amber_clkk_binned(m["L_edges"], 3000, 4000)
    W = np.linalg.cholesky(np.linalg.inv(np.asarray(cov))).T
    f_lsq = np.linalg.lstsq((W @ ta)[:, None], W @ tk, rcond=None)[0][0]
    assert au["factor"] == pytest.approx(f_lsq, rel=1e-9) and au["filter_ell"] == [3000, 4000]
    assert au["amplitude_fit"]["value"] == pytest.approx(au["factor"] * res["amplitude_fit"]["value"])
    chains = json.loads((out / "chains_amplitude" / "summary.json").read_text())["amber_units"]
    assert chains["components"]["ksz"]["factor"] == pytest.approx(au["factor"], rel=1e-9)
    assert "in AMBER(8, 4) units" in format_summary(res)


@pytest.mark.slow
def test_tiny_demo_resumes(tiny):
    out, _ = tiny
    fg = out / "templates_foreground"
    npz_time = (fg / "foreground.npz").stat().st_mtime_ns
    before = (fg / "dclkk_baseline.csv").read_text()
    (fg / "foreground.json").unlink()  # as if the step stopped after the template
    (fg / "dclkk_baseline.csv").unlink()
    res = run_demo(out, preset=TINY, quiet=True)
    steps = {name: how for name, how, _ in res["steps"]}
    assert steps.pop("templates (foreground)") == "ran" and set(steps.values()) == {"reused"}
    assert (fg / "foreground.npz").stat().st_mtime_ns == npz_time  # the template is reused
    assert (fg / "dclkk_baseline.csv").read_text() == before


def test_curved_presets_and_their_summary_line():
    """``--curved [--fast]`` run on CAR skies with the Fourier-mode mask off (refused on CAR),
    the default on ≥ 400 deg² at the paper's ℓ range with Hartlap ≥ 0.8; the summary's sizes
    line gives the footprint's area (against 2πΔα/360 (sin δ₁ − sin δ₀) in deg²)."""
    from ksztri_infer.demo.presets import CURVED, CURVED_FAST, DEFAULT, FAST, preset_for
    from ksztri_infer.demo.summary import _curved_sizes

    assert preset_for(False, False) is DEFAULT and preset_for(True, False) is FAST
    assert preset_for(False, True) is CURVED and preset_for(True, True) is CURVED_FAST
    for p in (CURVED, CURVED_FAST):
        assert p["sky"]["geometry"]["kind"] == "car"
        assert p["measure"]["fourier_mask"]["enabled"] is False
    g = CURVED["sky"]["geometry"]
    area = np.degrees(np.radians(20.0)) * np.degrees(np.sin(np.radians(10.5)) * 2)
    assert area >= 400
    n, nb = CURVED["measure"]["sims"]["n_cov"], 8  # the default L bins
    assert (n - nb - 2) / (n - 1) >= 0.8
    line = _curved_sizes(CURVED)
    assert f"({area:.0f} deg²)" in line and "ℓ 3000–4000" in line and g["dec_range_deg"] == [-10.5, 10.5]
    assert "(36 deg²)" in _curved_sizes(CURVED_FAST) and "3 L bins" in _curved_sizes(CURVED_FAST)
