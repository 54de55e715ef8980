"""Sources and ILC on an in-memory sky equal the file pipeline; seeds follow channel names."""

import json

import numpy as np
import pytest

from ksztri_infer.config import merge
from ksztri_infer.flatsky import read_map
from ksztri_infer.preprocess import (
    ArraySplitMaps,
    compute_ilc,
    run_ilc,
    run_sources,
    subtract_sources,
)
from ksztri_infer.sky import SkySimulator, simulate

SKY = {"geometry": {"shape": [64, 64], "res_arcmin": 1.0}, "lmax": 10000, "seed": 4,
       "mask": {"apod_arcmin": 6.0},
       "instrument": {"channels": ["f090", "f150", "p353"]},
       "output": {"dtype": "float64"},
       "components": {"point_sources": [
           {"y_arcmin": 30.5, "x_arcmin": 20.5, "flux_mjy": 300.0, "nu_ref_ghz": 150.0}]}}
SRC = {"instrument": "act_dr6_like", "filter": {"smooth_window": 31},
       "clusters": {"enabled": False},
       "holes": {"enabled": True, "flux_mjy": 100.0, "radius_arcmin": 2.0, "seed": 3}}
ILC = {"lmax": 5000.0, "smoothing": {"window": 31}, "instrument": "act_dr6_like"}


@pytest.fixture(scope="module")
def sky(tmp_path_factory):
    out = tmp_path_factory.mktemp("sky") / "run"
    simulate(SKY, out)
    sim = SkySimulator(SKY)
    return out, sim, sim.draw()


def _mem(sim, r):
    mask = sim.mask().astype(np.float32).astype(float)  # as mask.fits holds it
    return ArraySplitMaps.from_realization(r, mask)


def test_sources_in_memory_equal_the_written_output(sky, tmp_path):
    out, sim, r = sky
    summary = run_sources(SRC, out, tmp_path / "src")
    assert summary["n_holes"] >= 1
    result, maps = subtract_sources(_mem(sim, r), SRC)
    assert result.summary["n_point_sources"] == summary["n_point_sources"]
    for c in ("f090", "f150"):
        for k in range(4):
            written = read_map(tmp_path / "src" / "maps" / f"{c}_split{k}.fits")[1]
            assert np.array_equal(maps[c][k], written), (c, k)


def test_ilc_in_memory_equals_the_written_output(sky, tmp_path):
    out, sim, r = sky
    res = run_ilc(out, tmp_path / "ilc", ILC)
    mem = compute_ilc(_mem(sim, r), ILC)
    for v in res["summary"]["variants"]:
        np.testing.assert_array_equal(mem.weights[v], res["weights"][v])
        for k in range(4):
            written = read_map(tmp_path / "ilc" / v / f"ilc_split{k}.fits")[1]
            assert np.array_equal(mem.maps[v][k], written)
    with np.load(tmp_path / "ilc" / "ilc_spectra.npz") as z:
        np.testing.assert_array_equal(z["cl_tot_mv"], mem.spectra["cl_tot_mv"])


@pytest.mark.parametrize("sources_in", [None, ["f150"]])
def test_inpainting_independent_of_channel_order_and_subset(sky, sources_in):
    _, sim, r = sky
    splits = _mem(sim, r)
    cfg = merge(SRC, {"sources": {"channels": sources_in}})
    res_ab, ab = subtract_sources(splits, merge(cfg, {"use_channels": ["f090", "f150"]}))
    res_ba, ba = subtract_sources(splits, merge(cfg, {"use_channels": ["f150", "f090"]}))
    assert res_ab.summary["n_holes"] >= 1
    for c in ("f090", "f150"):
        for k in range(4):
            assert np.array_equal(ab[c][k], ba[c][k]), (c, k)
    if sources_in == ["f150"]:  # holes from f150 alone: f150 does not see f090 at all
        _, b = subtract_sources(splits, merge(cfg, {"use_channels": ["f150"]}))
        for k in range(4):
            assert np.array_equal(ab["f150"][k], b["f150"][k])
    # the inpainting did draw random numbers: another seed fills the holes differently
    _, other = subtract_sources(splits, merge(cfg, {"holes": {"seed": 4}}))
    assert not np.array_equal(other["f150"][0], ab["f150"][0])


def test_array_split_maps_checks_its_input(sky):
    _, sim, r = sky
    with pytest.raises(ValueError, match="same"):
        ArraySplitMaps(r.geometry, {"a": [r.maps["f150"][0]], "b": list(r.maps["f150"])})
    with pytest.raises(ValueError, match="shape"):
        ArraySplitMaps(r.geometry, {"a": [np.zeros((3, 3))]})
    s = ArraySplitMaps.from_realization(r)
    assert s.channels == ["f090", "f150", "p353"] and s.n_splits == 4
    assert s.headers["f150"]["FREQ"] == pytest.approx(r.channels[1].freq_ghz)
    m = s.read("f150", 0)
    m += 1.0  # a fresh, writable array
    assert not np.array_equal(m, r.maps["f150"][0])
    assert json.dumps(s.headers)
