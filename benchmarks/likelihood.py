"""Timing of one likelihood call (``ksztri bench``): 8 bins, grid templates.

The problem: the shipped (z_mid, Δz) grid restricted to its first 8 L bins as the kSZ
component (amplitude A_kSZ), a late-time kSZ table (the grid's ``clkk_late``) with its own
amplitude, a diagonal-plus-neighbour covariance from 400 simulations (Hartlap factor),
free (A_kSZ, A_late, z_mid, Δz). One call = prior + template interpolation + χ².
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["time_likelihood_call", "bench_likelihood"]


def bench_likelihood(n_bins: int = 8):
    """The benchmark's :class:`~ksztri_infer.inference.likelihood.Likelihood`."""
    from ksztri_infer.inference.components import GridComponent, TableComponent
    from ksztri_infer.inference.likelihood import Likelihood
    from ksztri_infer.inference.measurement import Measurement
    from ksztri_infer.inference.params import ParamSpace
    from ksztri_infer.inference.templates import load_grid
    from ksztri_infer.theory.templates import GRID_FILE, default_template_path

    path = default_template_path(GRID_FILE)
    grid, dzc, extra = load_grid(path)
    L = np.asarray(grid.L)[:n_bins]
    edges = None if grid.L_edges is None else np.asarray(grid.L_edges)[: n_bins + 1]
    fid = grid.eval(9.0, 2.0)[:n_bins]
    with np.load(path, allow_pickle=False) as d:
        late = np.asarray(d["clkk_late"], dtype=float)[:n_bins]
    sd = 0.3 * (fid + late)
    R = 0.2 ** np.abs(np.subtract.outer(np.arange(n_bins), np.arange(n_bins)))
    meas = Measurement(L, fid + late, R * np.outer(sd, sd), L_edges=edges, n_sims=400)
    comps = [GridComponent("ksz", meas, grid, amplitude="A_kSZ", dz_convention=dzc),
             TableComponent("late", meas, late, amplitude="A_late")]
    space = ParamSpace({"A_kSZ": {"uniform": [0, 50]}, "A_late": {"uniform": [0, 5]},
                        "z_mid": {"uniform": [6, 12]}, "dz": {"uniform": [0.6, 7]}})
    return Likelihood(meas, comps, space, correction="hartlap")


def time_likelihood_call(n_calls: int = 20000, seed: int = 0, n_bins: int = 8) -> float:
    """Seconds per :meth:`Likelihood.logpost` call at random points inside the priors."""
    lik = bench_likelihood(n_bins)
    rng = np.random.default_rng(seed)
    lo = np.array([0.0, 0.0, 6.0, 0.6])
    hi = np.array([50.0, 5.0, 12.0, 7.0])
    xs = list(lo + (hi - lo) * rng.random((n_calls, 4)))
    f = lik.logpost
    f(xs[0])
    t0 = time.perf_counter()
    for x in xs:
        f(x)
    return (time.perf_counter() - t0) / n_calls
