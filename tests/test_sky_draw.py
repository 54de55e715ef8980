"""The simulator's in-memory draw: equal to what ``simulate`` writes, components toggle cleanly."""

import numpy as np
import pytest

from ksztri_infer.flatsky import read_map
from ksztri_infer.sky import COMPONENTS, SkyRealization, SkySimulator, simulate

CFG = {"geometry": {"shape": [64, 80], "res_arcmin": 1.0}, "lmax": 8000,
       "mask": {"apod_arcmin": 8.0},
       "instrument": {"channels": ["f090", "f150", "p353"]},
       "output": {"dtype": "float64"}}


@pytest.fixture(scope="module")
def sim():
    return SkySimulator(CFG)


def test_draw_equals_the_written_maps(sim, tmp_path):
    simulate(CFG, tmp_path / "run", seed=11)
    r = sim.draw(11)
    assert isinstance(r, SkyRealization) and r.seed == 11 and r.n_splits == 4
    assert r.channel_names == ["f090", "f150", "p353"]
    for ch in r.channel_names:
        assert len(r.maps[ch]) == 4
        for k in range(4):
            written = read_map(tmp_path / "run" / "maps" / f"{ch}_split{k}.fits")[1]
            assert np.array_equal(r.maps[ch][k], written), (ch, k)
    # τ is harmonic in memory: its transform on the written geometry agrees to round-off
    np.testing.assert_allclose(r.tau_map(), read_map(tmp_path / "run" / "tau.fits")[1],
                               rtol=0, atol=1e-12)
    g, _ = read_map(tmp_path / "run" / "maps" / "f090_split0.fits")
    assert r.geometry.res_yx == g.res_yx and r.geometry.shape == g.shape
    hits = read_map(tmp_path / "run" / "hits.fits")[1]
    assert r.hits is not None and np.array_equal(r.hits.astype(np.float32), hits)
    with np.load(tmp_path / "run" / "catalog.npz") as z:
        cat = r.catalog["radio"]
        sel = cat.s_ref >= 1e-3 * sim.cfg.output.catalog_min_mjy
        np.testing.assert_array_equal(z["radio_s_ref_jy"], cat.s_ref[sel])
        assert z["clusters_y_arcmin2"].size <= len(r.catalog["clusters"])


def test_maps_are_read_only_and_planck_splits_one_array(sim):
    r = sim.draw(3)
    with pytest.raises(ValueError):
        r.maps["f150"][0][0, 0] = 1.0
    assert all(m is r.maps["p353"][0] for m in r.maps["p353"])
    assert not np.array_equal(r.maps["f150"][0], r.maps["f150"][1])  # independent noise


def test_component_toggle_changes_exactly_that_component(sim):
    full = sim.draw(5, keep_components=True)
    no_tsz = sim.draw(5, components={"tsz": False})
    assert "tsz" in full.components and "tsz" not in no_tsz.components
    g = sim.geometry
    for ch in full.channels:
        tsz = sim.beamed_map(full.channel_components[ch.name]["tsz"], ch)
        assert np.abs(tsz).max() > 1.0  # the tSZ is there
        for k in range(4):
            diff = full.maps[ch.name][k] - no_tsz.maps[ch.name][k]
            scale = np.abs(full.maps[ch.name][k]).max()
            np.testing.assert_allclose(diff, tsz, rtol=0, atol=1e-11 * scale)
    # the other draws are untouched: CMB, τ, sources, hits, noise
    assert np.array_equal(full.fields.bb, no_tsz.fields.bb)
    assert np.array_equal(full.tau, no_tsz.tau)
    np.testing.assert_array_equal(full.catalog["radio"].s_ref, no_tsz.catalog["radio"].s_ref)
    assert "clusters" not in no_tsz.catalog
    assert g.shape == full.maps["f090"][0].shape


def test_noise_off_and_only_some_components(sim):
    full = sim.draw(6)
    quiet = sim.draw(6, components={"noise": False})
    for ch in full.channels:
        n = sim.noise(6, ch, 2, full.hits)
        np.testing.assert_allclose(full.maps[ch.name][2] - quiet.maps[ch.name][2], n,
                                   atol=1e-10 * np.abs(full.maps[ch.name][2]).max())
        assert all(m is quiet.maps[ch.name][0] for m in quiet.maps[ch.name])
    only_cmb = sim.draw(6, components=["cmb"], channels=["f150"])
    assert only_cmb.components == {"cmb"} and only_cmb.channel_names == ["f150"]
    assert only_cmb.tau is None and only_cmb.hits is None and only_cmb.catalog == {}
    ref = sim.draw(6, components={n: n == "cmb" for n in COMPONENTS}).maps["f150"][0]
    assert np.array_equal(only_cmb.maps["f150"][0], ref)


def test_channel_subset_gives_the_same_maps(sim):
    a = sim.draw(9)
    b = sim.draw(9, channels=["f150"])
    for k in range(4):
        assert np.array_equal(a.maps["f150"][k], b.maps["f150"][k])


def test_bad_arguments(sim):
    with pytest.raises(ValueError, match="unknown component"):
        sim.draw(1, components={"dust": False})
    with pytest.raises(ValueError, match="unknown channel"):
        sim.draw(1, channels=["f220"])
    with pytest.raises(ValueError, match="seed"):
        sim.draw(-1)
