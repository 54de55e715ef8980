"""ksztri templates foreground on a small default-like sky: file, provenance, filter check,
positivity of the MV bias, component sum, hardened N0 (docs/foregrounds.md)."""

import subprocess
import sys

import numpy as np
import pytest

from ksztri_infer.estimator import KEstimator, harden_k
from ksztri_infer.flatsky import FlatSkyGeometry
from ksztri_infer.foregrounds.io import external_template, load_foreground_template
from ksztri_infer.foregrounds.spectra import n0_bh_footnote
from ksztri_infer.sky.cmb import cmb_spectra

CFG = """\
sky: {geometry: {shape: [200, 200], res_arcmin: 1.2}, lmax: 8000, mask: {apod_arcmin: 25.0}}
sources: {filter: {lmax: 8000}}
n_sims: 4
L_edges: [150.0, 250.0, 350.0]
estimators:
  - {name: mv, legs: [mv, mv, mv, mv]}
  - {name: one_leg_nulled, legs: [mv, tsz_cib_nulled, mv, mv]}
  - {name: mv_lh, legs: [mv, mv, mv, mv], hardening: lensing}
"""


@pytest.fixture(scope="module")
def tfile(tmp_path_factory):
    d = tmp_path_factory.mktemp("fg")
    (d / "cfg.yaml").write_text(CFG)
    out = d / "fg.npz"
    proc = subprocess.run([sys.executable, "-m", "ksztri_infer.cli", "templates", "foreground",
                           "--config", str(d / "cfg.yaml"), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out


def test_file_provenance_and_mv_bias_positive(tfile):
    t = load_foreground_template(tfile, "mv")
    assert "templates foreground" in t.provenance["command"]
    assert t.provenance["seeds"] == [0, 1, 2, 3] and t.provenance["config"]["n_sims"] == 4
    assert np.all(t.dclkk["total"] > 0), t.dclkk["total"]
    assert t.delta_A["total"] > 0
    # components add up to the total within the reported cross terms (an identity per sky)
    parts = sum(t.dclkk[c] for c in t.dclkk if c != "total")
    np.testing.assert_allclose(t.dclkk["total"] - parts, t.cross, rtol=1e-8, atol=1e-12)
    with np.load(tfile) as z:
        assert z["samples__mv__total"].shape == (4, 2)
    n = load_foreground_template(tfile, "one_leg_nulled")
    # nulling tSZ and CIB in one leg removes their bias (the radio residual need not fall)
    for c in ("tsz", "cib_clustered"):
        assert abs(n.delta_A[c]) < 0.2 * abs(t.delta_A[c]), (c, n.delta_A[c], t.delta_A[c])


def test_refuses_another_filter(tfile):
    t = load_foreground_template(tfile, "mv")
    rec = dict(t.filter)
    load_foreground_template(tfile, "mv", expect=rec)  # its own filter loads
    with pytest.raises(ValueError, match="another filter"):
        load_foreground_template(tfile, "mv", expect={**rec, "fingerprint": "0" * 16})
    with pytest.raises(ValueError, match="lmax"):
        load_foreground_template(tfile, "mv", expect={**rec, "lmax": 5000}, cl_tot=t.cl_tot,
                                 cl_tot_rtol=0.05)
    cl = {v: c * 1.10 for v, c in t.cl_tot.items()}
    with pytest.raises(ValueError, match="C\\^tot"):
        load_foreground_template(tfile, "mv", expect=rec, cl_tot=cl, cl_tot_rtol=0.05)
    load_foreground_template(tfile, "mv", expect=rec, cl_tot={v: c * 1.01 for v, c in t.cl_tot.items()},
                             cl_tot_rtol=0.05)
    with pytest.raises(ValueError, match="no estimator"):
        load_foreground_template(tfile, "nope")


def test_external_table_rebinned(tmp_path):
    L = np.arange(2.0, 600.0)
    p = tmp_path / "ext.csv"
    p.write_text("# websky-like test table\nL,dclkk,dclkk_err\n"
                 + "\n".join(f"{a},{3e-7 * a},{1e-8}" for a in L))
    out = external_template(p, [100.0, 200.0, 300.0])
    np.testing.assert_allclose(out["dclkk"], 3e-7 * np.array([155.556, 253.333]), rtol=2e-3)
    assert out["provenance"].startswith("websky") and out["dclkk_err"].shape == (2,)


def test_hardened_n0_footnote_equals_generic_route():
    g = FlatSkyGeometry((128, 128), 2.0)
    ell = np.arange(8001.0)
    cl_tot = 2 * np.pi * (60.0 + 3000.0 * np.exp(-ell / 1000.0)) / np.maximum(ell * (ell + 1), 1)
    cl_pk = 2 * np.pi / np.maximum(ell * (ell + 1), 1)
    k = KEstimator(g, cl_pk, cl_tot, 1500, 3000, Lmax=400.0)
    h = harden_k(k, ("lensing",), cl_grad=np.array(cmb_spectra().tt_grad))
    cl_fg = 2 * np.pi * 20.0 * (np.maximum(ell, 1) / 3000.0) ** 0.3 / np.maximum(ell * (ell + 1), 1)
    generic = h.n0_work(cl_ac=cl_fg, cl_bd=cl_fg, cl_ad=cl_fg, cl_bc=cl_fg)
    foot = n0_bh_footnote(h, cl_fg)
    sel = h.legs.out_mask & (k.work.lmap > 0)
    np.testing.assert_allclose(foot[sel], generic[sel], rtol=1e-8)
    # the footnote as printed (N^y for the contaminant's term) is not the fg-only N0
    lit = n0_bh_footnote(h, cl_fg, literal=True)
    assert np.max(np.abs(lit[sel] / generic[sel] - 1)) > 0.01
    # with the filter's own power both are N^BH = N^x / (1 − N^x N^y R²) of the estimator
    np.testing.assert_allclose(n0_bh_footnote(h, cl_tot, literal=True)[sel], h.n0_work()[sel],
                               rtol=1e-8)


def test_plot_writes_png(tfile, tmp_path):
    from ksztri_infer.foregrounds.plot import plot_foreground_templates

    ests = {e: load_foreground_template(tfile, e) for e in ("mv", "one_leg_nulled")}
    t = ests["mv"]
    out = plot_foreground_templates(tmp_path / "fg.png", ests, t.L_centers, t.clkk_fiducial)
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_same_seed_same_template():
    from ksztri_infer.foregrounds.templates import build_foreground_templates

    cfg = {"sky": {"geometry": {"shape": [128, 128], "res_arcmin": 1.5}, "lmax": 7000,
                   "mask": {"apod_arcmin": 20.0}},
           "sources": {"filter": {"lmax": 7000}}, "n_sims": 3, "seed": 7,
           "L_edges": [200.0, 400.0], "estimators": [{"name": "mv", "legs": ["mv"] * 4}]}
    a, b = build_foreground_templates(cfg), build_foreground_templates(cfg)
    for c in a["components"]:
        np.testing.assert_array_equal(a["estimators"]["mv"]["components"][c]["samples"],
                                      b["estimators"]["mv"]["components"][c]["samples"])
    assert a["estimators"]["mv"]["filter"] == b["estimators"]["mv"]["filter"]


def test_file_reads_as_a_likelihood_table(tfile):
    # the L array (= L_centers) lets a likelihood's table component read the file itself
    from ksztri_infer.inference.templates import header_convention, read_table

    t = load_foreground_template(tfile, "mv")
    L, vals, header = read_table(tfile, column="dclkk__mv__total")
    np.testing.assert_array_equal(L, t.L_centers)
    np.testing.assert_array_equal(vals, t.dclkk["total"])
    assert header_convention(header) == "unit"


def test_written_sky_config_checks():
    from ksztri_infer.config import ConfigError, as_dict
    from ksztri_infer.foregrounds.config import validate_foreground_config

    data = {"sky": "s", "sources": "p", "ilc": "i"}
    assert as_dict(validate_foreground_config({"data": data}).data) == data
    with pytest.raises(ConfigError, match="data.ilc"):
        validate_foreground_config({"data": {"sky": "s", "sources": "p"}})
    with pytest.raises(ConfigError, match="n_sims"):
        validate_foreground_config({"data": data, "n_sims": 4})
    with pytest.raises(ConfigError, match="mean_field"):
        validate_foreground_config({"data": data, "mean_field": "sims"})
