"""ℓ binning and compact low-ℓ mode vectors of alm arrays (``docs/sphere.md``, "Backend").

The protocol's :class:`~ksztri_infer.harmonic.LBinner`, ``CompactBinning`` and
``ModeSubset`` for alms in healpy ordering: every alm is weighted by its multiplicity (1
for m = 0, 2 for m > 0), so a bin's mean is over all 2ℓ+1 values of m and its count is
Σ_ℓ (2ℓ+1) over the bin.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..modes import BinningMethods, binning_setup
from . import alm as almlib

__all__ = ["AlmBinner", "CompactAlmBinning", "AlmModes"]


@dataclass(frozen=True, eq=False)
class AlmBinner(BinningMethods):
    """Means of real alm-grid fields in ``edges[i] ≤ ℓ < edges[i+1]`` (``mode_mask``: a
    boolean alm array; False leaves the mode out of every bin)."""

    geometry: Any
    edges: np.ndarray
    mode_mask: np.ndarray | None = None

    def __post_init__(self):
        for name, value in binning_setup(self.geometry, self.edges, self.mode_mask).items():
            object.__setattr__(self, name, value)

    def on_modes(self, modes: AlmModes) -> CompactAlmBinning:
        """This binning for compact vectors of ``modes`` (modes outside it are in no bin)."""
        n = self.geometry.hshape[0]
        idx_full = np.full(n, -1)
        idx_full[self._sel] = self._idx
        w_full = np.zeros(n)
        w_full[self._sel] = self._w
        idx, w = modes.take(idx_full), modes.take(w_full)
        sel = idx >= 0
        return CompactAlmBinning(sel, idx[sel], w[sel], self.counts)


@dataclass(frozen=True, eq=False)
class CompactAlmBinning:
    """:meth:`AlmBinner.bin` for compact vectors (the full binner's counts normalise)."""

    sel: np.ndarray
    idx: np.ndarray
    w: np.ndarray
    counts: np.ndarray

    def bin(self, values: np.ndarray) -> np.ndarray:
        s = np.bincount(self.idx, weights=self.w * np.asarray(values)[self.sel], minlength=self.counts.size)
        with np.errstate(invalid="ignore", divide="ignore"):
            return s / self.counts


class AlmModes:
    """The alms with ℓ ≤ ``l_cut`` of a geometry, in healpy order: the compact vector *is*
    the alm array of band-limit ``lmax_out`` = ⌊l_cut⌋ (``combine_legs`` computes it with
    one map2alm at that band-limit)."""

    def __init__(self, geometry, l_cut: float):
        self.geometry = geometry
        self.l_cut = float(l_cut)
        self.lmax_out = min(int(np.floor(self.l_cut + 1e-9)), int(geometry.lmax))
        if self.lmax_out < 0:
            raise ValueError(f"no alm has ℓ ≤ {l_cut}")
        self.index = almlib.transfer_index(self.lmax_out, geometry.lmax)[0]
        self.size = int(self.index.size)

    def take(self, harm: np.ndarray) -> np.ndarray:
        """The compact modes of an alm-grid array."""
        return np.asarray(harm)[self.index]

    def expand(self, compact: np.ndarray) -> np.ndarray:
        """A compact vector on the full alm grid (zero elsewhere)."""
        out = np.zeros(self.geometry.hshape, dtype=np.result_type(compact, complex))
        out[self.index] = compact
        return out
