"""The cost of the curved measurement (docs/sphere.md, "Curved measurement cost").

* The matrix-DFT low-band-limit analysis (``sphere.lowm``) against pixell's own
  ``curvedsky.map2alm`` with the pixel areas as ring weights (the route it replaces), on
  footprints with and without an RA wrap through 0°, and where it is (not) chosen.
* The SHT count of one RDN0 index is in tests/test_cli_bench.py (``--curved``).
* 2 MPI ranks of ``ksztri measure`` on a small CAR sky give the serial measurement.json
  numbers (slow; skipped without mpiexec/mpi4py).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pixell")


def _pixell_area_weighted(g, m, lmax):
    """Σ_i a_i Y*_ℓm T_i by pixell (cyl, ring weights = pixel areas in ducc's ring order)."""
    from pixell import curvedsky, enmap

    return curvedsky.map2alm(enmap.ndmap(np.asarray(m, float), g.wcs), lmax=lmax, spin=0, method="cyl",
                             weights=g._weights(), nthread=1)


@pytest.mark.parametrize("dec, ra", [((-12.0, 8.0), (-10.0, 10.0)), ((-40.0, -20.0), (340.0, 15.0))])
def test_lowm_analysis_equals_pixell(dec, ra):
    from ksztri_infer.sphere import CarGeometry
    from ksztri_infer.sphere.lowm import lowm_map2alm, use_lowm

    g = CarGeometry.from_footprint(30.0, dec, ra)  # 360 rows per π: a few dozen pixels a side
    m = np.random.default_rng(1).standard_normal(g.shape)
    lmax = 40
    ref = _pixell_area_weighted(g, m, lmax)
    got = lowm_map2alm(g, m, lmax)
    assert got.shape == ref.shape and got.dtype == np.complex128
    assert np.max(np.abs(got - ref)) < 1e-12 * np.max(np.abs(ref))
    assert use_lowm(g, lmax)
    # CarGeometry.map2harm takes this route and gives the same alms (the K products' call)
    h = g.map2harm(m.copy(), check=False, lmax=lmax, quadrature=True, overwrite=True)
    assert np.max(np.abs(h - ref)) < 1e-12 * np.max(np.abs(ref))


def test_lowm_is_not_chosen_where_the_fft_is_cheaper():
    from ksztri_infer.sphere import CarGeometry
    from ksztri_infer.sphere.lowm import use_lowm

    band = CarGeometry.from_footprint(30.0, (-30.0, 30.0), (0.0, 60.0))
    assert use_lowm(band, 30) and not use_lowm(band, band.lmax)  # the high-ℓ analyses stay pixell's
    assert not use_lowm(CarGeometry.from_footprint(30.0), 30)  # the full sky: pixell's exact 2d
    wide = CarGeometry.from_footprint(30.0, (-30.0, 30.0), None)  # all RA: the padded FFT costs nothing
    assert not use_lowm(wide, 200)


_DRIVER = """
import json, sys
import numpy as np
from ksztri_infer.measure.library import MeasurementLibrary
from ksztri_infer.measure.preparation import prepare
import yaml

maps, mask, cfg_path, out = sys.argv[1:5]
setup = prepare(maps, mask, yaml.safe_load(open(cfg_path)))
lib = MeasurementLibrary(setup, out + "/cache")
rec = {"clkk": lib.clkk(), "rdn0": lib.rdn0()["cross"], "mcn0": lib.mcn0()["cross"],
       "transfer": lib.transfer().values, "cov": lib.covariance().matrix,
       "mf": lib.mean_field().halves[0]["abc"]}
if setup.cfg.executor.kind != "mpi" or __import__("mpi4py.MPI").MPI.COMM_WORLD.Get_rank() == 0:
    vals = {k: np.asarray(v).real.ravel().tolist() for k, v in rec.items()}
    json.dump(vals, open(out + "/terms.json", "w"))
"""


def _car_ilc(root):
    """4 CAR splits (20′ pixels, 32° × 32° across RA 0°), their spectra and an apodized mask."""
    from astropy.io import fits

    from ksztri_infer.sphere import CarGeometry
    from ksztri_infer.sphere.simtools import analysis_mask

    g = CarGeometry.from_footprint(20.0, (-16.0, 16.0), (344.0, 16.0))
    ell = np.maximum(np.arange(2000.0), 2.0)
    cl = 1e-4 * (1.0 + (ell / 300.0) ** -2)
    rng = np.random.default_rng(5)
    sig = g.harm2map(g.gaussian_harm(cl, rng))

    def write(path, data):
        h = g.wcs.to_header()
        h["NAXIS"], h["NAXIS1"], h["NAXIS2"], h["KSZBACK"] = 2, g.shape[1], g.shape[0], "car"
        path.parent.mkdir(parents=True, exist_ok=True)
        fits.PrimaryHDU(np.asarray(data, np.float64), header=h).writeto(path)

    for k in range(4):
        write(root / "mv" / f"ilc_split{k}.fits", sig + g.harm2map(g.gaussian_harm(4 * cl, rng)))
    np.savez(root / "ilc_spectra.npz", cl_tot_mv=5 * cl)
    write(root / "mask.fits", analysis_mask(g.shape, g.wcs, apod_arcmin=120.0, edge_arcmin=20.0))
    return root, root / "mask.fits"


@pytest.mark.slow
def test_two_rank_mpi_car_measurement_equals_serial(tmp_path):
    """The mean field, MCN0, RDN0 (MC), transfer, covariance and C^KK of a CAR measurement
    run by 2 MPI ranks (``executor.kind: mpi``) are the serial ones (each simulation's
    streams are keyed by its index, so the split of indices between ranks changes nothing)."""
    import json
    import os
    import subprocess
    import sys

    import yaml
    from test_measure_mpi import _mpiexec

    cmd, why = _mpiexec()
    if cmd is None:
        pytest.skip(why)
    maps, mask = _car_ilc(tmp_path / "ilc")
    driver = tmp_path / "driver.py"
    driver.write_text(_DRIVER)
    cfg = {"lmin": 150, "lmax": 450, "L_edges": [20.0, 60.0, 100.0], "filter": {"pksz": "flat"},
           "fourier_mask": {"enabled": False},
           "sims": {"n_rdn0": 4, "n_cov": 8, "n_transfer": 2, "n_n1": 0, "n_calibration": 1}}
    env = dict(os.environ, KSZTRI_FFT_THREADS="1", KSZTRI_SHT_THREADS="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    got = {}
    for kind, prefix in (("serial", []), ("mpi", [*cmd, "-n", "2"])):
        path = tmp_path / f"{kind}.yaml"
        path.write_text(yaml.safe_dump(dict(cfg, executor={"kind": kind})))
        out = tmp_path / kind
        out.mkdir()
        args = [*prefix, sys.executable, str(driver), str(maps), str(mask), str(path), str(out)]
        proc = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        got[kind] = json.loads((out / "terms.json").read_text())
        # each rank wrote its own share of the simulations: all 4 mean-field/RDN0 entries exist
        assert len(list((out / "cache").glob("sims-*/*.npz"))) == 4
    for key, ref in got["serial"].items():
        assert np.all(np.isfinite(ref)) and np.any(np.asarray(ref) != 0), key
        np.testing.assert_allclose(got["mpi"][key], ref, rtol=1e-10, atol=0, err_msg=key)


def _kinds(log, analysis, work, Lmax):
    """The counted transforms grouped as ``benchmarks.curved_cost.transforms_per_sim``."""
    out = {}
    for op, ny, nx, lmax, _ in log.calls:
        if op == "alm2map":
            key = "analysis_alm2map" if (ny, nx) == analysis.shape else "leg_alm2map"
            assert (ny, nx) in (analysis.shape, work.shape)
        else:
            key = "k_map2alm" if (ny, nx, lmax) == (*work.shape, Lmax) else "analysis_map2alm"
            assert key == "k_map2alm" or ((ny, nx), lmax) == (analysis.shape, analysis.lmax)
        out[key] = out.get(key, 0) + 1
    return out


@pytest.fixture
def bench(monkeypatch):
    """``ksztri_infer.benchmarks.<name>`` from this checkout's benchmarks/ (an editable
    install elsewhere maps the package to its own; as tests/test_cli_bench.py)."""
    import importlib
    from pathlib import Path

    import ksztri_infer.benchmarks as pkg

    monkeypatch.setattr(pkg, "__path__", [str(Path(__file__).parents[1] / "benchmarks"), *pkg.__path__])
    return lambda name: importlib.import_module(f"ksztri_infer.benchmarks.{name}")


def test_cost_model_counts_the_transforms_of_every_simulation(tmp_path, bench):
    """The timing model's transform lists (benchmarks/curved_cost.py) are what an RDN0 index,
    a covariance simulation and a transfer injection of the measurement call (counted)."""
    transforms_per_sim = bench("curved_cost").transforms_per_sim
    cm = bench("curved_measure")
    count_shts, curved_rdn0_objects = cm.count_shts, cm.curved_rdn0_objects
    from ksztri_infer.measure.cache import ResultCache
    from ksztri_infer.measure.terms import MeanField, MeanFieldSubtractedSpectrum, SimTerms, TransferInjection

    Lmax = 60
    pair, sims, data, geom = curved_rdn0_objects(60.0, 120.0, Lmax, 20.0, ((-8.0, 8.0), (-8.0, 8.0)),
                                                 res_arcmin=10.0)
    work = pair.work
    assert work.shape[0] > geom.shape[0]  # a working grid finer than the analysis grid
    task = SimTerms(pair, sims, ResultCache(tmp_path, "s", {}), data)
    task(0)
    with count_shts() as log:
        task(1)
    assert _kinds(log, geom, work, Lmax) == transforms_per_sim("rdn0")
    mf = MeanField(pair, [task.cache.load(i) for i in (0, 1)])
    with count_shts() as log:
        MeanFieldSubtractedSpectrum(mf, sims.with_ksz("cov", None, None), ResultCache(tmp_path, "c", {}))(0)
    assert _kinds(log, geom, work, Lmax) == transforms_per_sim("cov")
    cl_tt = np.full(geom.lmax + 1, 1e-6)
    inj = TransferInjection(pair, geom, sims.mask, np.full(geom.lmax + 1, 1e-5), cl_tt, 0,
                            ResultCache(tmp_path, "t", {}))
    with count_shts() as log:
        inj(0)
    assert _kinds(log, geom, work, Lmax) == transforms_per_sim("transfer")


@pytest.mark.parametrize("flip", [False, True])
def test_whole_ring_transforms_equal_pixell(flip):
    """A footprint spanning all RA: map2harm / harm2map straight through ducc0
    (``sphere.ringsht``) give pixell's cyl transforms (pixel-area ring weights), for RA
    running either way along the columns."""
    from pixell import curvedsky, enmap

    from ksztri_infer.sphere import CarGeometry
    from ksztri_infer.sphere.ringsht import whole_rings

    g = CarGeometry.from_footprint(60.0, (-25.0, 35.0), None, lmax=120)
    if flip:  # the same rings with RA increasing along the columns
        w = g.wcs.deepcopy()
        w.wcs.cdelt[0] *= -1
        w.wcs.crpix[0] = g.shape[1] + 1 - w.wcs.crpix[0]
        g = CarGeometry(g.shape, w, g.lmax)
    assert whole_rings(g) and not whole_rings(CarGeometry.from_footprint(60.0, (-25.0, 35.0), (0.0, 90.0)))
    m = np.random.default_rng(2).standard_normal(g.shape)
    ref = _pixell_area_weighted(g, m, g.lmax)
    got = g.map2harm(m, lmax=g.lmax)
    assert np.max(np.abs(got - ref)) < 1e-12 * np.max(np.abs(ref))
    assert np.array_equal(g.map2harm(m.copy(), overwrite=True), got)
    h = g.gaussian_harm(np.ones(g.lmax + 1), np.random.default_rng(3))
    ref_map = curvedsky.alm2map(h, enmap.zeros(g.shape, g.wcs), spin=0, method="cyl", nthread=1)
    assert np.max(np.abs(g.harm2map(h) - ref_map)) < 1e-12 * np.max(np.abs(ref_map))
