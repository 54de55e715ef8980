"""The low-multipole modes of a grid, |l| ≤ l_cut, as a compact vector.

Quadratic-estimator spectra at L ≤ L_max need only the few hundred half-plane modes
inside that disc, out of the grid's ~10⁵. :class:`CompactModes` stores them in the
half plane's row-major order (the order of ``harm[geometry.lmap <= l_cut]``) and gets
them from a real map with a pruned transform (:func:`~.fft.rfft2_columns`: every row's
1D transform, then the l_y transform of only the l_x columns that hold modes in the
disc), about half the cost of a full 2D transform. Conventions: ``docs/conventions.md``
("Fourier conventions"; the compact values equal those of ``map2harm``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import fft

if TYPE_CHECKING:
    from .geometry import FlatSkyGeometry

__all__ = ["CompactModes"]


class CompactModes:
    """The half-plane modes of ``geometry`` with |l| ≤ ``l_cut``."""

    def __init__(self, geometry: FlatSkyGeometry, l_cut: float):
        full = geometry.lmap <= float(l_cut)
        if not full.any():
            raise ValueError(f"no mode of the grid has |l| ≤ {l_cut}")
        self.geometry = geometry
        self.l_cut = float(l_cut)
        self.full = full
        self.ncols = int(np.nonzero(full.any(axis=0))[0].max()) + 1
        self.sel = full[:, : self.ncols]
        self.lx = geometry.lxmap[full]
        self.ly = geometry.lymap[full]
        self.size = int(full.sum())

    def take(self, harm: np.ndarray) -> np.ndarray:
        """The compact modes of a half-plane array (shape ``geometry.hshape``)."""
        return harm[:, : self.ncols][self.sel]

    def forward(self, m: np.ndarray) -> np.ndarray:
        """The compact modes of ``geometry.map2harm(m)``, by a pruned transform (m unchecked:
        callers pass maps they built from checked inputs)."""
        return fft.rfft2_columns(m, self.ncols, scale=self.geometry.pixel_area)[self.sel]

    def expand(self, compact: np.ndarray) -> np.ndarray:
        """A compact vector on the full half plane (zero elsewhere)."""
        out = np.zeros(self.geometry.hshape, dtype=np.result_type(compact, complex))
        out[self.full] = compact
        return out
