"""One RDN0 simulation index of ``ksztri measure`` on the sphere, in SHT units
(``ksztri bench --curved``, key ``rdn0_simulation_sht_units``; ``docs/sphere.md``,
"Curved measurement cost").

The measurement's own objects on a CAR footprint: the analysis grid of the lmax rule
(Nyquist ≥ lmax + L_max/2 + band, ``measure.inputs.analysis_grid``), an apodized mask,
data-tuned Gaussian simulations of 4 splits (:class:`~ksztri_infer.measure.simsets.GaussianSimSet`),
the plain K pair and :class:`~ksztri_infer.measure.terms.SimTerms` with the data filtered
once beforehand. One index in its steady state (s = simulation idx was drawn by the
previous index as its MCN0 partner): drawing, masking and filtering s' = idx + 1, every K
of the mean field, MCN0 and RDN0 and their spectra. The unit is one alm2map at the
filter's lmax onto the footprint of the estimator's working grid, timed in the same run.
Times are the process's CPU seconds (``time.process_time``: on a shared machine wall
time measures the neighbours; with one SHT thread the two agree on an idle one), the
fastest of the repeats; ``wall_seconds`` is given too.
:func:`count_shts` counts (and times) every ``CarGeometry`` transform of a block of code.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["count_shts", "ShtLog", "curved_rdn0_objects", "time_curved_rdn0_simulation"]


@dataclass
class ShtLog:
    """The transforms of a :func:`count_shts` block: ``calls`` is a list of
    (op, grid rows, grid columns, lmax, CPU seconds), op ``"alm2map"`` or ``"map2alm"``."""

    calls: list = field(default_factory=list)

    def summary(self) -> dict:
        """``{"op rows×cols lmax": [count, seconds]}`` (JSON-ready)."""
        out = {}
        for op, ny, nx, lmax, sec in self.calls:
            k = f"{op} {ny}x{nx} lmax={lmax}"
            c = out.setdefault(k, [0, 0.0])
            c[0] += 1
            c[1] += sec
        return out

    @property
    def seconds(self) -> float:
        return float(sum(c[-1] for c in self.calls))


@contextlib.contextmanager
def count_shts():
    """Count and time every ``CarGeometry.map2harm`` / ``harm2map`` inside the block
    (yields a :class:`ShtLog`)."""
    from ksztri_infer.sphere.geometry import CarGeometry

    log = ShtLog()
    fwd, inv = CarGeometry.map2harm, CarGeometry.harm2map

    def map2harm(self, m, *args, **kw):
        lmax = kw.get("lmax", args[1] if len(args) > 1 else None)
        t0 = time.process_time()
        out = fwd(self, m, *args, **kw)
        log.calls.append(("map2alm", *self.shape, self.lmax if lmax is None else int(lmax),
                          time.process_time() - t0))
        return out

    def harm2map(self, h, *args, **kw):
        t0 = time.process_time()
        out = inv(self, h, *args, **kw)
        log.calls.append(("alm2map", *self.shape, self.lmax, time.process_time() - t0))
        return out

    CarGeometry.map2harm, CarGeometry.harm2map = map2harm, harm2map
    try:
        yield log
    finally:
        CarGeometry.map2harm, CarGeometry.harm2map = fwd, inv


def curved_rdn0_objects(lmin, lmax, Lmax, band, footprint, splits=4, res_arcmin=1.0, seed=0):
    """(pair, sims, filtered data, analysis grid) of the module doc's measurement."""
    from ksztri_infer.estimator import EstimatorSpec, build_estimator_pair
    from ksztri_infer.measure.inputs import analysis_grid
    from ksztri_infer.measure.kspectra import KPair, leg_dtype_for
    from ksztri_infer.measure.simsets import GaussianSimSet, SplitSpectra
    from ksztri_infer.sphere import CarGeometry
    from ksztri_infer.sphere.simtools import analysis_mask

    from .core import default_spectra

    cmb, pksz, ctot = default_spectra()
    dec, ra = footprint
    native = CarGeometry.from_footprint(res_arcmin, dec, ra)
    geom = analysis_grid(native, lmax, Lmax, band)
    n = geom.lmax + 1
    noise = ctot[:n] - cmb[:n] - pksz[:n]
    sig = (cmb[:n] + pksz[:n])[None, None, :]
    sp = SplitSpectra(["mv"], sig, [noise[None, None, :] * splits for _ in range(splits)], n - 1)
    mask = analysis_mask(geom.shape, geom.wcs, apod_arcmin=60.0, edge_arcmin=10.0)
    sims = GaussianSimSet("bench", geom, mask, sp, seed=seed, n_cal=0)
    spec = EstimatorSpec(lmin, lmax, Lmax, "none", crop=False)
    k, _ = build_estimator_pair(geom, spec, ("mv",) * 4, {"mv": ctot}, pksz, None)
    pair = KPair(k, k, ("mv",) * 4, np.linspace(20.0, Lmax, 9), leg_dtype=leg_dtype_for(geom))
    data_sims = GaussianSimSet("bench-data", geom, mask, sp, seed=seed + 1, n_cal=0)
    data = pair.filter(data_sims.splits(0), "data")
    return pair, sims, data, geom


def _unit_seconds(pair, geom, repeats: int) -> float:
    """The fastest of ``repeats`` alm2maps at the filter's lmax onto the working grid."""
    k = pair.est["ab"]
    h = k.legs.to_work(geom.gaussian_harm(np.ones(geom.lmax + 1), np.random.default_rng(0)), "map")
    k.work.harm2map(h, check=False)
    times = []
    for _ in range(max(int(repeats), 3)):
        t0 = time.process_time()
        k.work.harm2map(h, check=False)
        times.append(time.process_time() - t0)
    return float(np.min(times))


def time_curved_rdn0_simulation(lmin=3000.0, lmax=4000.0, Lmax=300.0, band=500.0, footprint=None,
                                splits=4, repeats=1, res_arcmin=1.0) -> dict:
    """Seconds, SHT units and the transforms of one steady-state RDN0 index (module doc)."""
    from ksztri_infer.measure.cache import ResultCache
    from ksztri_infer.measure.terms import SimTerms

    from .curved import DEFAULT_FOOTPRINT

    footprint = DEFAULT_FOOTPRINT if footprint is None else footprint
    pair, sims, data, geom = curved_rdn0_objects(lmin, lmax, Lmax, band, footprint, splits, res_arcmin)
    times, wall = [], []
    unit0 = _unit_seconds(pair, geom, 3)
    with tempfile.TemporaryDirectory() as tmp:
        task = SimTerms(pair, sims, ResultCache(tmp, "bench", {}), data)
        task(0)  # warm-up: s' = simulation 1 kept for the next index
        for r in range(max(int(repeats), 1)):
            with count_shts() as log:
                t0, c0 = time.perf_counter(), time.process_time()
                task(r + 1)
                times.append(time.process_time() - c0)
                wall.append(time.perf_counter() - t0)
    unit = min(unit0, _unit_seconds(pair, geom, 3))  # timed before and after the index
    sec = float(np.min(times))  # the least contended of the repeats (a shared machine)
    return {
        "seconds": sec,
        "wall_seconds": float(np.min(wall)),
        "sht_unit_seconds": unit,
        "sht_units": sec / unit,
        "sht_seconds": log.seconds,
        "transforms": len(log.calls),
        "by_kind": log.summary(),
        "analysis_grid": list(geom.shape),
        "analysis_lmax": int(geom.lmax),
        "work_grid": list(pair.work.shape),
        "splits": int(splits),
        "peak_rss_gb": _peak_rss_gb(),
    }


def _peak_rss_gb() -> float:
    """The process's peak resident memory so far (``resource.getrusage``; Linux: kB), GB."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
