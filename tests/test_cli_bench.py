"""`ksztri bench` and the CLI dispatcher."""

import json

import pytest

from ksztri_infer.cli import main


def test_bench_json_keys_and_counts(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = main(["bench", "--grid", "256", "--res", "2.0", "--lmin", "1000", "--lmax", "2000",
               "--repeats", "1", "--json", "--out", str(out)])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert json.loads(out.read_text()) == res
    assert res["grid"] == [256, 256]
    assert res["fft_seconds"] > 0
    ops = {k: v for k, v in res.items() if isinstance(v, dict)}
    for name in ("k_reconstruction", "k_normalisation", "analytic_n0", "lensing_normalisation",
                 "hardened_k_reconstruction", "split4_k_set_cross_spectrum"):
        assert set(ops[name]) >= {"seconds", "fft_units", "transforms"}
        assert ops[name]["seconds"] > 0
    # transform counts of the performance model (identical legs share the filtered map)
    assert ops["k_reconstruction"]["transforms"] == 2
    assert ops["k_reconstruction_two_maps"]["transforms"] == 3
    assert ops["k_normalisation"]["transforms"] == 2
    assert ops["split4_k_set_cross_spectrum"]["transforms"] == 4 + 6


def test_bench_table(capsys):
    assert main(["bench", "--grid", "128", "--res", "4.0", "--lmin", "800", "--lmax", "1500",
                 "--repeats", "1"]) == 0
    text = capsys.readouterr().out
    assert "FFT units" in text and "k_reconstruction" in text


@pytest.mark.slow
def test_bench_likelihood_only(capsys):
    assert main(["bench", "--likelihood-only", "--repeats", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) == {"template_interpolator_seconds", "likelihood_call_seconds"}
    assert 0 < res["template_interpolator_seconds"] < res["likelihood_call_seconds"] < 1e-3


def test_bad_input_gives_one_line_and_exit_2(capsys):
    rc = main(["bench", "--grid", "128", "--splits", "3"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "splits must be ≥ 4" in err[0]
    assert main(["bench", "--grid", "128", "--res", "4.0", "--lmax", "5000"]) == 2
    assert "Nyquist" in capsys.readouterr().err


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "bench" in capsys.readouterr().out


def test_bench_curved_json_keys(capsys, monkeypatch):
    """``--curved``: the SHT-unit keys next to the flat keys, in one run (tiny footprint)."""
    pytest.importorskip("ksztri_infer.sphere.geometry")
    from pathlib import Path

    import ksztri_infer.benchmarks as bench_pkg

    # the checkout's benchmarks/ (an editable install elsewhere maps the package to its own)
    monkeypatch.setattr(bench_pkg, "__path__", [str(Path(__file__).parents[1] / "benchmarks"),
                                                *bench_pkg.__path__])
    rc = main(["bench", "--curved", "--grid", "128", "--res", "4.0", "--lmin", "100", "--lmax", "200",
               "--Lmax", "100", "--footprint", "-5", "5", "-5", "5", "--norm-lmax", "300",
               "--repeats", "1", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["grid"] == [128, 128] and res["k_reconstruction"]["transforms"] == 2  # the flat keys
    for key in ("sht_unit_seconds", "k_recon_sht_units", "k_split_set_sht_units", "k_norm_seconds"):
        assert res[key] > 0 and res[key] == res["curved"][key]
    cur = res["curved"]
    assert cur["footprint_deg"] == {"dec": [-5.0, 5.0], "ra": [-5.0, 5.0]}
    assert cur["norm_lmax"] == 300 and cur["Lmax"] == 100
    assert cur["k_recon_sht_units"] == pytest.approx(cur["k_recon_seconds"] / cur["sht_unit_seconds"])
    # one RDN0 index: 4 splits drawn (alm2map + map2alm each on the analysis grid), 4 leg maps,
    # 33 K products at L_max (6 + 1 mean field, 12 + 1 MCN0, 12 + 1 RDN0)
    sim = cur["rdn0_simulation"]
    assert res["rdn0_simulation_sht_units"] == cur["rdn0_simulation_sht_units"] > 0
    assert sim["transforms"] == 45
    kinds = {}
    for k, (n, _) in sim["by_kind"].items():  # "op NYxNX lmax=L"
        op, lm = k.split(" ")[0], int(k.split("lmax=")[1])
        kinds[(op, "K" if lm == 100 else "leg")] = kinds.get((op, "K" if lm == 100 else "leg"), 0) + n
    assert kinds == {("alm2map", "leg"): 8, ("map2alm", "leg"): 4, ("map2alm", "K"): 33}
