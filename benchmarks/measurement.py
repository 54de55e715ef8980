"""Timing of one RDN0 simulation of ``ksztri measure`` (for ``ksztri bench``).

One simulation index of the mean-field/MCN0/RDN0 loop in its steady state (indices run
in order, so s = simulation idx was drawn by the previous index as its MCN0 partner):
drawing the partner s' = simulation idx + 1 (signal + per-split noise, masking),
filtering its legs, and every K combination the loop needs — K(s,s) for the mean field, K(s,s') and
K(s',s) for MCN0, K(d,s) and K(s,d) for RDN0, cross-split and coadd spectra — on the
measurement's analysis grid, with the data's legs filtered once beforehand. The K's are
needed at L ≤ L_max only: their forward transforms are pruned ones (about half a full
transform each), reported as ``pruned_transforms`` among ``transforms``.
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from ksztri_infer.estimator import EstimatorSpec, build_estimator_pair
from ksztri_infer.flatsky import FlatSkyGeometry, count_transforms, fourier_mask, patch_mask
from ksztri_infer.flatsky import fft as fftmod
from ksztri_infer.measure.cache import ResultCache
from ksztri_infer.measure.kspectra import KPair
from ksztri_infer.measure.simsets import GaussianSimSet, SplitSpectra
from ksztri_infer.measure.terms import SimTerms

__all__ = ["time_rdn0_simulation"]


def time_rdn0_simulation(
    grid: int,
    res_arcmin: float,
    splits: int,
    lmin: float,
    lmax: float,
    spectra,
    Lmax: float = 300.0,
    band: float = 500.0,
    repeats: int = 3,
) -> dict:
    """Seconds, transforms and analysis-grid shape of one RDN0 simulation (module doc)."""
    cmb, pksz, ctot = spectra
    native = FlatSkyGeometry((grid, grid), res_arcmin)
    geom = native.resampled(min(lmax + 0.5 * Lmax + band, native.nyquist))
    n = int(np.ceil(geom.lmap.max())) + 2
    noise = ctot[:n] - cmb[:n] - pksz[:n]
    sig = (cmb[:n] + pksz[:n])[None, None, :]
    sp = SplitSpectra(["mv"], sig, [noise[None, None, :] * splits for _ in range(splits)], n - 1)
    mask = patch_mask(geom, 60.0, 10.0)
    fm = fourier_mask(geom, 90, 50)
    sims = GaussianSimSet("bench", geom, mask, sp, seed=0, n_cal=0, mode_mask=fm)
    spec = EstimatorSpec(lmin, lmax, Lmax, "none", crop=False)
    k, _ = build_estimator_pair(geom, spec, ("mv",) * 4, {"mv": ctot}, pksz, fm)
    pair = KPair(k, k, ("mv",) * 4, np.linspace(5, Lmax, 9))
    data = pair.filter(GaussianSimSet("bench-data", geom, mask, sp, seed=1, n_cal=0).splits(0), "data")
    times, transforms, pruned = [], 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        cache = ResultCache(tmp, "bench", {})
        task = SimTerms(pair, sims, cache, data)
        task(0)  # warm-up (plans)
        for r in range(repeats):
            idx = r + 1
            if r == 0:
                with count_transforms() as c:
                    task(idx)
                transforms, pruned = c.total, c.pruned
                continue
            t0 = time.perf_counter()
            task(idx)
            times.append(time.perf_counter() - t0)
    x = np.random.default_rng(0).standard_normal(geom.shape)
    fftmod.rfft2(x)
    t_fft = []
    for _ in range(25):
        t0 = time.perf_counter()
        fftmod.rfft2(x)
        t_fft.append(time.perf_counter() - t0)
    return {
        "seconds": float(np.median(times)) if times else float("nan"),
        "transforms": int(transforms),
        "pruned_transforms": int(pruned),
        "analysis_grid": list(geom.shape),
        "analysis_fft_seconds": float(np.median(t_fft)),
    }
