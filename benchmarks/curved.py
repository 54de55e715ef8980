"""Timing of the curved-sky K estimator in SHT units (``ksztri bench --curved``).

L_max defaults to the measurement's default last L edge (300; ``--Lmax`` sets it). The
unit (``sht_unit_seconds``) is one alm2map at the filter's ℓ_max onto the footprint
of the estimator's working grid (``geometry.estimator_grid``: the footprint on the
coarsest CAR grid with N ≥ 2ℓ_max + 1 rows; ``docs/sphere.md``), the median of a few,
timed in the same run. Operations, each the median of ``repeats`` after a warm-up:

* ``k_recon_sht_units``: one K from two harmonic legs (alms): one alm2map per leg at
  ℓ_max, the product, one map2alm pruned at L_max, kept as the measurement keeps it (the
  compact alms L ≤ L_max, ``work.compact_modes``; ``measure/kspectra.py``) (target ≤ 2.5
  units); ``k_recon_full_sht_units``: the same returned as the full working-grid alm array
  (``reconstruct_work``);
* ``k_split_set_sht_units``: a 4-split K set and its cross-only spectrum as the
  measurement computes it: 4 leg maps, the 6 symmetric pair products, each one map2alm
  at L_max kept compact, and the binned C^× (target ≤ 10 units);
* ``rdn0_simulation_sht_units``: one steady-state RDN0 simulation index of 4 splits as
  ``ksztri measure`` runs it on CAR (:mod:`.curved_measure`: drawing, masking and
  filtering s', every K of the mean field, MCN0 and RDN0 and their spectra) on the
  measurement's analysis grid (Nyquist ≥ ℓ_max + L_max/2 + ``band``), over the same unit
  timed in CPU seconds before and after it (:mod:`.curved_measure`; target ≤ 30 units);
  its transforms by kind under ``rdn0_simulation``;
* ``k_norm_seconds``: the normalisation and analytic N0 of one K at ``norm_lmax``
  (default 5000), through the package's K estimator (``build_k_estimator``) on a :class:`CarGeometry`
  (filters on the alm grid + Gauss–Legendre quadrature; target ≤ 1 s on 2 cores), and
  ``k_norm_1d_seconds``, the same with the 1D functions of ``sphere.normalisation``.
"""

from __future__ import annotations

import time

import numpy as np

from ksztri_infer.estimator import (
    EstimatorSpec,
    SplitKSet,
    build_k_estimator,
    cross_split_power,
    filter_splits,
)
from ksztri_infer.filter_schema import DEFAULT_L_EDGES

__all__ = ["run_curved_bench", "DEFAULT_FOOTPRINT"]

#: 20° × 20° at the equator: (dec range, RA range) in degrees
DEFAULT_FOOTPRINT = ((-10.0, 10.0), (-10.0, 10.0))


def _median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(max(int(repeats), 1)):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _geometry(lmax: int, footprint):
    from ksztri_infer.sphere.geometry import CarGeometry

    dec, ra = footprint
    # 1′ pixels: 10800 rows ≥ 2 lmax + 1 up to lmax = 5399
    if 2 * lmax + 1 > 10800:
        raise ValueError(f"lmax={lmax} needs more than 10800 rows; the curved bench runs lmax ≤ 5399")
    return CarGeometry.from_footprint(1.0, dec, ra, lmax=lmax)


def _k(geom, spectra, lmin, lmax, Lmax):
    """The plain K estimator of the measurement's builder (``docs/estimator.md``)."""
    cmb, pksz, ctot = spectra
    spec = EstimatorSpec(lmin, lmax, Lmax, "none", crop=True)
    return build_k_estimator(geom, spec, pksz, ctot, cl_grad=cmb)


def _compact_recon(k, ta, tb, modes):
    """K of legs (ta, tb) on the compact modes L ≤ L_max (the measurement's K)."""
    return k.combine(k.filter_leg(ta, "a", "ta"), k.filter_leg(tb, "b", "tb"), modes)


def _compact_split_spectrum(k, splits, modes, binner):
    """The binned cross-only C^× of a symmetric split set kept compact (measure/kspectra.py)."""
    maps = filter_splits(k, splits, "a", "splits")
    m = len(maps)
    pairs = {(i, j): k.combine(maps[i], maps[j], modes) for i in range(m) for j in range(i + 1, m)}
    return binner.bin(cross_split_power(SplitKSet(k, pairs, m, True)))


def _norm_seconds(geom_for, spectra, lmin, lmax, Lmax, repeats):
    from ksztri_infer.sphere import normalisation as nm

    _, pksz, ctot = spectra
    g = geom_for(lmax)

    def via_estimator():
        k = _k(g, spectra, lmin, lmax, Lmax)
        return k.norm_work, k.n0_work()

    def via_1d():
        gw, fw = nm.k_kernels(pksz, ctot, None, lmin, lmax)
        n = nm.quadratic_normalisation(gw, fw, Lmax, lmax)
        return nm.gaussian_n0(gw, gw, Lmax, lmax, cl_ac=ctot, cl_bd=ctot, cl_ad=ctot, cl_bc=ctot,
                              norm_ab=n, norm_cd=n)

    return _median_time(via_estimator, repeats), _median_time(via_1d, repeats)


def run_curved_bench(lmin: float = 3000, lmax: float = 4000, Lmax: float | None = None, splits: int = 4,
                     repeats: int = 3, footprint=DEFAULT_FOOTPRINT, norm_lmax: int = 5000, seed: int = 0,
                     band: float = 500.0):
    """The curved-sky timings (module doc) as a JSON-ready dict."""
    from ksztri_infer.sphere.quadrature import sht_threads

    from .core import default_spectra
    from .curved_measure import time_curved_rdn0_simulation

    lmax_i = int(np.floor(lmax))
    # default: the measurement's default last L edge (filter_schema.DEFAULT_L_EDGES)
    Lmax = float(DEFAULT_L_EDGES[-1] if Lmax is None else Lmax)
    if splits < 4:
        raise ValueError(f"splits must be ≥ 4 for the cross-split estimator, got {splits}")
    spectra = default_spectra()
    geom = _geometry(lmax_i, footprint)
    k = _k(geom, spectra, lmin, lmax, Lmax)
    _ = k.norm_work
    work = k.work
    rng = np.random.default_rng(seed)
    maps = [geom.gaussian_harm(spectra[2], rng) for _ in range(splits)]
    h_work = k.legs.to_work(maps[0], "map")
    unit = _median_time(lambda: work.harm2map(h_work, check=False), max(repeats, 3))
    modes = work.compact_modes(k.Lmax)
    binner = work.binner(np.linspace(20, k.Lmax, 21)).on_modes(modes)
    recon = _median_time(lambda: _compact_recon(k, maps[0], maps[1], modes), repeats)
    recon_full = _median_time(lambda: k.reconstruct_work(maps[0], maps[1]), repeats)
    split_set = _median_time(lambda: _compact_split_spectrum(k, maps[:4], modes, binner), repeats)
    norm_est, norm_1d = _norm_seconds(lambda lm: _geometry(lm, footprint), spectra, lmin, int(norm_lmax),
                                      min(Lmax, float(norm_lmax)), repeats)
    sim = time_curved_rdn0_simulation(lmin, lmax, Lmax, band, footprint, splits, repeats=1)
    (dec, ra) = footprint
    return {
        "footprint_deg": {"dec": list(dec), "ra": list(ra)},
        "input_grid": list(geom.shape),
        "work_grid": list(work.shape),
        "work_res_arcmin": work.res_arcmin,
        "lmin": float(lmin), "lmax": float(lmax), "Lmax": k.Lmax,
        "sht_threads": sht_threads(),
        "sht_unit_seconds": unit,
        "k_recon_seconds": recon,
        "k_recon_sht_units": recon / unit,
        "k_recon_full_sht_units": recon_full / unit,
        "k_split_set_seconds": split_set,
        "k_split_set_sht_units": split_set / unit,
        "rdn0_simulation_seconds": sim["seconds"],
        "rdn0_simulation_sht_units": sim["sht_units"],  # CPU seconds over its own CPU-timed unit
        "rdn0_simulation": sim,
        "norm_lmax": int(norm_lmax),
        "norm_Lmax": min(Lmax, float(norm_lmax)),
        "k_norm_seconds": norm_est,
        "k_norm_1d_seconds": norm_1d,
    }
