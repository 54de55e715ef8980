"""User-supplied noise simulations for the bias simulations (``docs/measurement.md``).

A path template with ``{sim}``, ``{split}`` and ``{variant}`` (e.g.
``noise/{variant}/sim{sim:03d}_split{split}.fits``) names one noise-only map per
simulation, split and leg variant, on the data's (native) grid, in μK_CMB, unmasked. Maps
are read one at a time, checked, cropped harmonically to the analysis grid and added to
the Gaussian signal before masking; each simulation set takes its own block of
simulation numbers (so no two sets reuse a noise map). Missing files or a library too
small for the requested simulations fail before the loops start.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..flatsky.geometry import FlatSkyGeometry
from ..flatsky.io import read_map

__all__ = ["NoiseLibrary"]


@dataclass
class NoiseLibrary:
    template: str
    native: FlatSkyGeometry
    geometry: FlatSkyGeometry
    variants: list
    m: int

    def path(self, sim: int, split: int, variant: str) -> Path:
        try:
            return Path(self.template.format(sim=int(sim), split=int(split), variant=variant))
        except (KeyError, IndexError, ValueError) as exc:
            raise ValueError(
                f"sims.noise_files {self.template!r} must use only {{sim}}, {{split}} and {{variant}}"
            ) from exc

    def check(self, n_sims: int) -> None:
        """Every file of simulations 0 … n_sims−1 exists (one clear error otherwise)."""
        for sim in range(n_sims):
            for k in range(self.m):
                for v in self.variants:
                    p = self.path(sim, k, v)
                    if not p.is_file():
                        raise ValueError(
                            f"noise simulation {p} does not exist ({n_sims} noise simulations × {self.m} "
                            f"splits × {len(self.variants)} variants are needed)"
                        )

    def read(self, sim: int, split: int, variant: str) -> np.ndarray:
        """Harmonic noise map on the analysis grid."""
        p = self.path(sim, split, variant)
        g, data = read_map(p)
        if g.shape != self.native.shape or not np.allclose(g.res_yx, self.native.res_yx, rtol=1e-6):
            raise ValueError(
                f"noise simulation {p} has geometry {g.shape}, the data have {self.native.shape}"
            )
        if not np.all(np.isfinite(data)):
            raise ValueError(f"noise simulation {p} contains NaN or inf")
        return self.native.transfer_harm(self.native.map2harm(data), self.geometry)
