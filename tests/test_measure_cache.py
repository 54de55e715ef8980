"""The result cache heals: a damaged entry is deleted, logged and recomputed, and the
measurement is bit-identical to an uninterrupted run's (docs/measurement.md, "Resuming
and parallel runs")."""

import json
import shutil

import numpy as np
import pytest
import yaml
from measure_helpers import make_ilc_dir, merged_config

from ksztri_infer.cli import main
from ksztri_infer.measure.cache import CHECKSUM_KEY, ResultCache, entry_checksum

CFG = {
    "lmin": 2000,
    "lmax": 3500,
    "L_edges": [150.0, 300.0, 450.0],
    "filter": {"pksz": "flat"},
    "sims": {"n_rdn0": 4, "n_cov": 6, "n_transfer": 2, "n_n1": 0},
}


def _truncate(p):
    b = p.read_bytes()
    p.write_bytes(b[: len(b) // 2])


def _flip(p, where=0.5):
    b = bytearray(p.read_bytes())
    b[int(len(b) * where)] ^= 0x10
    p.write_bytes(bytes(b))


def _tamper(p):
    """A valid NPZ whose arrays no longer match the checksum stored with them."""
    with np.load(p) as z:
        arrays = dict(z)
    k = next(k for k in sorted(arrays) if k != CHECKSUM_KEY)
    arrays[k] = arrays[k] * (1 + 1e-15) + 1e-300
    np.savez(p, **arrays)


def _legacy(p):
    """The entry as written before checksums existed (same arrays, no checksum)."""
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files if k != CHECKSUM_KEY}
    np.savez(p, **arrays)


def test_entries_carry_a_checksum_and_damaged_ones_count_as_missing(tmp_path, capsys):
    c = ResultCache(tmp_path, "t", {"a": 1})
    arrays = {"x": np.arange(5.0), "z": np.array([1 + 2j, 3j]), "s": np.float64(2.5)}
    for i in range(6):
        c.save(i, **{k: v * (i + 1) for k, v in arrays.items()})
    with np.load(c.path(0)) as z:
        assert str(z[CHECKSUM_KEY]) == entry_checksum({k: z[k] for k in z.files if k != CHECKSUM_KEY})
    got = c.load(2)
    assert set(got) == {"x", "z", "s"}
    np.testing.assert_array_equal(got["z"], arrays["z"] * 3)
    _truncate(c.path(1))
    _flip(c.path(2))
    _tamper(c.path(3))
    _legacy(c.path(4))
    c.path(5).write_bytes(b"")
    capsys.readouterr()
    assert c.missing(range(7)) == [1, 2, 3, 5, 6]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4, err
    for line, idx in zip(err, (1, 2, 3, 5)):
        assert line.startswith(f"cache: t-{c.hash}/{idx:06d}.npz unreadable (")
        assert line.endswith("), recomputed")
    assert "checksum mismatch" in err[2]
    assert [c.path(i).exists() for i in range(6)] == [True, False, False, False, True, False]
    np.testing.assert_array_equal(c.load(4)["x"], arrays["x"] * 5)  # legacy entries still load
    with pytest.raises(ValueError, match="000001.npz is missing"):
        c.load(1)
    with pytest.raises(ValueError, match=CHECKSUM_KEY):
        c.save(7, **{CHECKSUM_KEY: np.ones(1)})


@pytest.fixture(scope="module")
def sky(tmp_path_factory):
    root = tmp_path_factory.mktemp("ilc_cache")
    make_ilc_dir(root, seed=21, shape=(128, 128))
    return root


def _measure(sky, out, cfg, capfd):
    p = out.parent / f"{out.name}.yaml"
    p.write_text(yaml.safe_dump(cfg))
    capfd.readouterr()
    rc = main(["measure", "--maps", str(sky), "--out", str(out), "--config", str(p), "--quiet", "--no-plots"])
    err = capfd.readouterr().err  # the file descriptor: worker processes log there too
    assert rc == 0, err
    m = json.loads((out / "measurement.json").read_text())
    m.pop("elapsed_s")
    with np.load(out / "measurement_sims.npz") as z:
        arrays = dict(z)
    return m, arrays, err.strip().splitlines()


@pytest.mark.parametrize("executor", ["serial", pytest.param("processes", marks=pytest.mark.slow)])
def test_damaged_cache_entries_are_recomputed_bit_identically(sky, tmp_path, capfd, executor):
    cfg = merged_config(CFG, executor={"kind": executor, "processes": 2})
    ref, ref_arrays, err = _measure(sky, tmp_path / "ref", cfg, capfd)
    assert err == []
    out = tmp_path / "damaged"
    shutil.copytree(tmp_path / "ref", out)
    (out / "measurement.json").unlink()
    cache = out / "cache"
    (sims,), (cov,), (tra,) = (list(cache.glob(f"{t}-*")) for t in ("sims", "covariance", "transfer"))
    _truncate(sims / "000001.npz")
    _flip(cov / "000002.npz", 0.3)  # inside a spectrum (the checksum is the last array)
    _tamper(tra / "000000.npz")
    _legacy(sims / "000003.npz")
    legacy_bytes = (sims / "000003.npz").read_bytes()
    m, arrays, err = _measure(sky, out, cfg, capfd)
    assert len(err) == 3, err
    assert sorted(e.split()[1] for e in err) == sorted(
        [f"{sims.name}/000001.npz", f"{cov.name}/000002.npz", f"{tra.name}/000000.npz"])
    assert m == ref  # clkk, cov, every bias term: the same floats
    assert set(arrays) == set(ref_arrays)
    for k in arrays:
        assert np.array_equal(arrays[k], ref_arrays[k]), k
    # the recomputed entries are whole again; the legacy one was used as it was
    for p in (sims / "000001.npz", cov / "000002.npz", tra / "000000.npz"):
        assert (p.read_bytes() == (tmp_path / "ref" / "cache" / p.parent.name / p.name).read_bytes())
    assert (sims / "000003.npz").read_bytes() == legacy_bytes
    # a third run finds nothing to heal
    assert _measure(sky, out, cfg, capfd)[2] == []
