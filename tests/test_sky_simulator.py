"""``ksztri simulate``: config validation, outputs, reproducibility, atomic writes."""

import json
import multiprocessing as mp
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits

from ksztri_infer.cli import main as cli_main
from ksztri_infer.config import ConfigError
from ksztri_infer.flatsky import FlatSkyGeometry, read_map
from ksztri_infer.sky import SkySimulator, dbdt, load_config, simulate

SMALL = {"geometry": {"shape": [128, 160], "res_arcmin": 1.0}, "lmax": 8000,
         "mask": {"apod_arcmin": 10.0}, "output": {"write_patchy_ksz": True}}


def _small(**over):
    from ksztri_infer.config import merge

    return merge(SMALL, over)


# ------------------------------------------------------------------- config
def test_default_config_is_the_documented_default():
    cfg = load_config(None)
    assert list(cfg.geometry.shape) == [2400, 2400] and cfg.geometry.res_arcmin == 0.5
    assert cfg.instrument.preset == "act_dr6_like"
    sim = SkySimulator(None)
    assert [c.name for c in sim.instrument.channels] == ["f090", "f150", "p217", "p353", "p545"]
    assert sim.n_splits == 4
    assert sim.geometry.area == pytest.approx((20 * np.pi / 180) ** 2, rel=1e-12)


def test_config_is_a_frozen_object():
    import dataclasses

    from ksztri_infer.config import as_dict

    cfg = load_config({"instrument": {"overrides": {"f090": {"lknee": 3000.0}}}})
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lmax = 1
    assert cfg.instrument.overrides["f090"]["lknee"] == 3000.0
    with pytest.raises(TypeError):
        cfg.instrument.overrides["f090"] = {}
    assert load_config(as_dict(cfg)) == cfg == load_config(cfg)
    assert as_dict(cfg)["instrument"]["overrides"] == {"f090": {"lknee": 3000.0}}


@pytest.mark.parametrize("cfg,key", [
    ({"geometry": {"shape": [128, 128], "pixel": 1}}, "geometry.pixel"),
    ({"components": {"radio": {"enabled": True, "fluxcut": 3}}}, "components.radio.fluxcut"),
    ({"instrument": {"overrides": {"f090": {"noise_uk_arcmin": -3.0}}}},
     "instrument.overrides.f090.noise_uk_arcmin"),
    ({"instrument": {"overrides": {"f150": {"fwhm_arcmin": 5000.0}}}},
     "instrument.overrides.f150.fwhm_arcmin"),
    ({"geometry": {"shape": [128, 128], "res_arcmin": 2.0}, "lmax": 8000}, "lmax"),
    ({"geometry": {"shape": [128, 128], "res_arcmin": -1.0}}, "geometry.res_arcmin"),
    ({"instrument": {"preset": "nope"}}, "instrument.preset"),
    ({"instrument": {"overrides": {"f999": {"lknee": 1.0}}}}, "instrument.overrides.f999"),
    ({"components": {"tsz": {"d3000": -1.0}}}, "components.tsz.d3000"),
    ({"components": {"point_sources": [{"y_arcmin": 1.0, "x_arcmin": 1.0}]}},
     "components.point_sources[0].flux_mjy"),
    ({"output": {"dtype": "int8"}}, "output.dtype"),
])
def test_bad_config_names_the_key(cfg, key, tmp_path):
    full = _small()
    from ksztri_infer.config import merge

    full = merge(full, cfg)
    with pytest.raises(ConfigError) as exc:
        simulate(full, tmp_path / "out")
    assert key in str(exc.value)
    assert not (tmp_path / "out").exists()  # failed before any work


def test_beam_larger_than_patch_from_preset(tmp_path):
    cfg = _small(geometry={"shape": [16, 16], "res_arcmin": 0.25}, lmax=4000)
    with pytest.raises(ConfigError, match="beam FWHM"):
        simulate(cfg, tmp_path / "o")


def test_cli_bad_config_exit_code(tmp_path, capsys):
    p = tmp_path / "bad.yaml"
    p.write_text("geometry:\n  shape: [64, 64]\n  res_arcmin: 1.0\nlmax: 5000\nfoo: 1\n")
    rc = cli_main(["simulate", "--config", str(p), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "foo" in err[0]
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ outputs
@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    p = out / "cfg.yaml"
    p.write_text(json.dumps(SMALL))  # JSON is YAML
    rc = cli_main(["simulate", "--config", str(p), "--out", str(out / "run"), "--seed", "7",
                   "--preview", "--quiet"])
    assert rc == 0
    return out / "run"


def test_outputs_written(small_run):
    maps = sorted(p.name for p in (small_run / "maps").glob("*.fits"))
    assert maps == sorted(f"{c}_split{k}.fits" for c in ("f090", "f150", "p217", "p353", "p545")
                          for k in range(4))
    for name in ("mask.fits", "hits.fits", "truth.json", "truth_spectra.npz", "catalog.npz",
                 "tau.fits", "patchy_ksz.fits",
                 "preview_maps.png", "preview_spectra.png"):
        assert (small_run / name).is_file(), name
    assert not list(small_run.rglob("*.part"))
    g, m = read_map(small_run / "maps" / "f150_split0.fits")
    assert g.shape == (128, 160) and g.res_arcmin == pytest.approx(1.0)
    hdr = fits.getheader(small_run / "maps" / "f150_split0.fits")
    assert hdr["CTYPE1"] == "RA---CAR" and hdr["BUNIT"] == "uK_CMB"
    truth = json.loads((small_run / "truth.json").read_text())
    assert truth["seed"] == 7 and truth["instrument"]["n_splits"] == 4
    assert truth["geometry"]["shape"] == [128, 160]
    assert truth["d3000_injected"]["f150"]["late_ksz"] == pytest.approx(2.0)
    assert truth["d3000_injected"]["p217"]["tsz"] < 0.01  # tSZ null
    assert truth["d3000_injected"]["f150"]["radio_below_s_cal"] == pytest.approx(
        3.1 * (149 / 148) ** (2 * -0.5) * np.exp(0.5 * (0.3 * 2 * np.log(149 / 148)) ** 2)
        * (dbdt(148.0) / dbdt(149.0)) ** 2, rel=1e-6)
    assert truth["components"]["radio"]["n_drawn"] > 0
    with np.load(small_run / "truth_spectra.npz", allow_pickle=False) as z:
        assert z["f150__cmb"].shape == (8001,)
    with np.load(small_run / "catalog.npz", allow_pickle=False) as z:
        assert np.all(z["radio_s_ref_jy"] >= 1e-3)
        assert z["radio_flux_f090_jy"].shape == z["radio_s_ref_jy"].shape
        assert np.all(z["clusters_y_arcmin2"] >= 1e-5)
    # tau.fits is the modulation: the local patchy-kSZ power follows 1 + τ
    tau = read_map(small_run / "tau.fits")[1]
    pk = read_map(small_run / "patchy_ksz.fits")[1]
    assert 0 < tau.std() < 0.5 and pk.std() > 0
    mask = read_map(small_run / "mask.fits")[1]
    assert mask.min() == 0.0 and mask.max() == pytest.approx(1.0)


def test_planck_splits_identical_act_splits_independent(small_run):
    d = small_run / "maps"
    p = [read_map(d / f"p353_split{k}.fits")[1] for k in range(4)]
    assert all(np.array_equal(p[0], x) for x in p[1:])
    a = [read_map(d / f"f150_split{k}.fits")[1] for k in range(4)]
    diff01, diff23 = a[0] - a[1], a[2] - a[3]
    # split differences are pure noise: independent between pairs (harmonic correlation over
    # l > 2000, where many modes exist; the 1/f part puts the map variance in a few modes)
    g = FlatSkyGeometry((128, 160), 1.0)
    h01, h23 = g.map2harm(diff01), g.map2harm(diff23)
    sel = g.lmap > 2000
    r = np.sum((h01 * np.conj(h23)).real[sel]) / np.sqrt(
        np.sum(np.abs(h01[sel]) ** 2) * np.sum(np.abs(h23[sel]) ** 2))
    assert abs(r) < 0.03
    # and their power is 2 × the split noise spectrum (white part at high l)
    sim = SkySimulator(SMALL)
    nl = sim.instrument.channel("f150").noise_spectrum(8000, 4, per_split=True)
    sel = (g.lmap > 6000) & (g.lmap < 8000)
    p01 = np.mean(g.power(h01)[sel])
    assert p01 / (2 * np.mean(np.interp(g.lmap[sel], np.arange(8001), nl))) == pytest.approx(
        1.0, abs=0.08)


def test_measured_components_track_input(small_run):
    truth = json.loads((small_run / "truth.json").read_text())
    lc = np.array(truth["measured_spectra"]["ell_centers"])
    cmb = np.array(truth["measured_spectra"]["bb"]["cmb"])
    inj = np.array(truth["injected_spectra"]["channels"]["f150"]["cmb"])
    ell = np.array(truth["injected_spectra"]["ell"])
    ref = np.interp(lc, ell, inj)
    sel = (lc > 500) & (lc < 3000)
    assert np.median(np.abs(cmb[sel] / ref[sel] - 1)) < 0.25  # one small sky: loose


# ------------------------------------------------------------- reproducible
def _f150_split1(seed, cfg):
    sim = SkySimulator(cfg)
    common = sim.draw_common(seed)
    ch = sim.instrument.channel("f150")
    return sim.beamed_map(sim.channel_sky(common, ch), ch) + sim.noise(seed, ch, 1,
                                                                       sim.hits(seed))


def test_same_seed_same_maps_in_other_process_and_subset(small_run, tmp_path):
    ref = read_map(small_run / "maps" / "f150_split1.fits")[1]
    again = _f150_split1(7, SMALL).astype(np.float32)
    assert np.array_equal(ref, again)
    # another process computes the same numbers
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        other = pool.apply(_f150_split1, (7, SMALL)).astype(np.float32)
    assert np.array_equal(ref, other)
    # streams are named, not ordered: simulating only f150 gives the same f150 maps
    sub = _small(instrument={"channels": ["f150"]})
    simulate(sub, tmp_path / "sub", seed=7)
    assert np.array_equal(read_map(tmp_path / "sub" / "maps" / "f150_split1.fits")[1], ref)


def test_same_maps_with_other_fft_thread_count(small_run, monkeypatch):
    monkeypatch.setenv("KSZTRI_FFT_THREADS", "2")
    ref = read_map(small_run / "maps" / "f150_split1.fits")[1]
    assert np.array_equal(ref, _f150_split1(7, SMALL).astype(np.float32))


def test_different_seed_independent(small_run, tmp_path):
    cfg = _small(components={"cmb": {"enabled": True}})
    a = _f150_split1(7, cfg)
    b = _f150_split1(8, cfg)
    assert not np.allclose(a, b)
    g = FlatSkyGeometry((128, 160), 1.0)
    ha, hb = g.map2harm(a), g.map2harm(b)
    sel = (g.lmap > 1000) & (g.lmap < 6000)
    r = np.sum((ha * np.conj(hb)).real[sel]) / np.sqrt(
        np.sum(np.abs(ha[sel]) ** 2) * np.sum(np.abs(hb[sel]) ** 2))
    assert abs(r) < 0.05


# -------------------------------------------------------------- atomicity
def test_interrupted_run_leaves_no_partial_fits(tmp_path, monkeypatch):
    calls = {"n": 0}
    from astropy.io import fits as afits

    real = afits.PrimaryHDU.writeto

    def flaky(self, name, *a, **k):
        calls["n"] += 1
        if calls["n"] == 6:
            # write half a file, then die (as a kill would)
            Path(name).write_bytes(b"SIMPLE  =                    T" + b" " * 100)
            raise KeyboardInterrupt("simulated interruption")
        return real(self, name, *a, **k)

    monkeypatch.setattr(afits.PrimaryHDU, "writeto", flaky)
    with pytest.raises(KeyboardInterrupt):
        simulate(_small(), tmp_path / "run", seed=1)
    files = list((tmp_path / "run").rglob("*"))
    assert not [f for f in files if f.name.endswith(".part")]
    for f in files:
        if f.suffix == ".fits":
            with fits.open(f) as h:  # every FITS that exists is complete
                assert h[0].data.shape == (128, 160)


def test_fourier_mask_option_and_holes(tmp_path):
    cfg = _small(output={"apply_fourier_mask": True, "write_tau": False,
                         "write_patchy_ksz": False},
                 instrument={"channels": ["f150"]}, mask={"holes": [[60.0, 80.0, 12.0]]})
    simulate(cfg, tmp_path / "fm", seed=3)
    g, m = read_map(tmp_path / "fm" / "maps" / "f150_split0.fits")
    h = g.map2harm(m)
    stripe = (np.abs(g.lxmap) < 90) | (np.abs(g.lymap) < 50)
    assert np.abs(h[stripe]).max() < 1e-5 * np.abs(h[~stripe]).max()
    mask = read_map(tmp_path / "fm" / "mask.fits")[1]
    yy, xx = np.mgrid[0:128, 0:160] + 0.5
    assert np.all(mask[(yy - 60) ** 2 + (xx - 80) ** 2 < 144] == 0)
    assert mask[20:40, 20:40].min() > 0.99
    assert not (tmp_path / "fm" / "tau.fits").exists()
