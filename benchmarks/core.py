"""Timing harness behind ``ksztri bench``: core operations in units of one real 2D FFT.

The unit is one real-to-complex FFT of the input grid (``fft_seconds``). Each operation
reports wall seconds (median of repeats), ``fft_units = seconds / fft_seconds``, the
number of transforms it performs (counted by the FFT backend, on whatever grid it runs)
and ``work_fft_units``: the same time in FFTs of the estimators' working grid (the
smallest alias-free grid for l ≤ lmax, L ≤ Lmax; ``docs/estimator.md``, "Performance model").
"""

from __future__ import annotations

import time

import numpy as np

from ksztri_infer.estimator import (
    EstimatorSpec,
    LensingEstimator,
    SplitKSet,
    build_k_estimator,
    cross_split_spectrum,
)
from ksztri_infer.flatsky import Binner, FlatSkyGeometry, count_transforms, gaussian_harm
from ksztri_infer.flatsky import fft as fftmod

__all__ = ["run_core_bench", "default_spectra"]


def default_spectra(lmax: int = 20000):
    """Analytic ACT-like spectra for timing (μK²): CMB-like tail + kSZ + white noise."""
    ell = np.maximum(np.arange(lmax + 1, dtype=float), 2.0)
    cmb = 2 * np.pi * 5000.0 * (ell / 220.0) ** 0.2 * np.exp(-((ell / 1300.0) ** 1.25)) / (ell * (ell + 1))
    pksz = 2 * np.pi * 2.0 / (ell * (ell + 1))
    noise = np.full(ell.size, (12.0 * np.pi / 10800.0) ** 2)
    return cmb, pksz, cmb + pksz + noise


def _time(fn, repeats: int):
    """Median wall time of ``fn`` over ``repeats`` runs (after one warm-up) and its transforms."""
    fn()
    times = []
    with count_transforms() as c:
        fn()
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), c.total


def run_core_bench(grid: int = 2048, splits: int = 4, res_arcmin: float = 0.5, lmin: float = 3000,
                   lmax: float = 4000, Lmax: float | None = None, repeats: int = 3, seed: int = 0):
    """Time the core operations; returns the JSON-ready dict of ``ksztri bench`` (seconds,
    FFT units and transforms per operation; module doc, ``docs/estimator.md``)."""
    geom = _geometry(grid, splits, res_arcmin, lmax)
    rng = np.random.default_rng(seed)
    spectra = default_spectra()
    x = rng.standard_normal(geom.shape)
    fft_seconds, _ = _time(lambda: fftmod.rfft2(x), max(repeats, 5))
    maps = [gaussian_harm(geom, spectra[2], rng) for _ in range(splits)]
    k, ops = _operations(geom, lmin, lmax, Lmax, maps, spectra)
    xw = rng.standard_normal(k.work.shape)
    work_fft_seconds, _ = _time(lambda: fftmod.rfft2(xw), max(repeats, 5))
    out = {
        "grid": [grid, grid],
        "res_arcmin": res_arcmin,
        "work_grid": list(k.work.shape),
        "lmin": lmin,
        "lmax": lmax,
        "Lmax": k.Lmax,
        "fft_backend": fftmod.backend_name(),
        "fft_threads": fftmod._threads_for(geom.shape),
        "fft_seconds": fft_seconds,
        "work_fft_seconds": work_fft_seconds,
    }
    from ksztri_infer.theory.templates import time_template_interpolator

    out["template_interpolator_seconds"] = min(time_template_interpolator(n_calls=20000, seed=s)
                                               for s in range(repeats))
    from .measurement import time_rdn0_simulation

    rd = time_rdn0_simulation(grid, res_arcmin, splits, lmin, lmax, spectra, repeats=max(repeats, 6))
    out[f"rdn0_simulation_{splits}split"] = {
        "seconds": rd["seconds"],
        "fft_units": rd["seconds"] / fft_seconds,
        "work_fft_units": rd["seconds"] / rd["analysis_fft_seconds"],
        "transforms": rd["transforms"],
        "pruned_transforms": rd["pruned_transforms"],
        "analysis_grid": rd["analysis_grid"],
    }
    for name, fn in ops.items():
        sec, nt = _time(fn, repeats)
        out[name] = {
            "seconds": sec,
            "fft_units": sec / fft_seconds,
            "work_fft_units": sec / work_fft_seconds,
            "transforms": nt,
        }
    return out


def _geometry(grid: int, splits: int, res_arcmin: float, lmax: float) -> FlatSkyGeometry:
    """The N×N input grid; ValueError for a grid, split count or lmax the bench cannot run."""
    if grid < 64:
        raise ValueError(f"grid must be ≥ 64 pixels, got {grid}")
    if splits < 4:
        raise ValueError(f"splits must be ≥ 4 for the cross-split estimator, got {splits}")
    geom = FlatSkyGeometry((grid, grid), res_arcmin)
    if lmax > geom.nyquist:
        raise ValueError(f"lmax={lmax} exceeds the grid's Nyquist {geom.nyquist:.0f} at {res_arcmin}'")
    return geom


def _operations(geom, lmin, lmax, Lmax, maps, spectra):
    """The K estimator (normalised) and the timed operations: name → callable."""
    cmb, pksz, ctot = spectra
    t, t2 = maps[0], maps[1]

    def new_k(crop=True, hardening="none"):
        spec = EstimatorSpec(lmin, lmax, Lmax, hardening, crop=crop)
        return build_k_estimator(geom, spec, pksz, ctot, cl_grad=cmb)

    k = new_k()
    _ = k.norm_work
    k_full = new_k(crop=False)
    _ = k_full.norm_work
    hk = new_k(hardening="lensing")
    _ = hk._coeffs
    edges = np.linspace(20, k.Lmax, 21)
    binner = Binner(k.work, edges)
    ops = {
        "k_reconstruction": lambda: k.reconstruct(t),
        "k_reconstruction_two_maps": lambda: k.reconstruct(t, t2),
        "k_reconstruction_uncropped": lambda: k_full.reconstruct(t),
        "k_normalisation": lambda: new_k().norm_work,
        "analytic_n0": lambda: k.n0_work(),
        "lensing_normalisation": lambda: LensingEstimator(
            geom, cmb, ctot, lmin, lmax, Lmax=Lmax
        ).norm_work,
        "hardened_k_reconstruction": lambda: hk.reconstruct(t),
        f"split{len(maps)}_k_set_cross_spectrum": lambda: cross_split_spectrum(
            SplitKSet.from_splits(k, maps), binner=binner
        ),
    }
    return k, ops
