"""User-supplied noise simulations for the bias simulations (``docs/measurement.md``).

A path template with ``{sim}``, ``{split}`` and ``{variant}`` (e.g.
``noise/{variant}/sim{sim:03d}_split{split}.fits``) names one noise-only map per
simulation, split and leg variant, on the data's (native) grid, in μK_CMB, unmasked. Maps
are read one at a time, checked, cropped harmonically to the analysis grid and added to
the Gaussian signal before masking; each simulation set takes its own block of
simulation numbers (so no two sets reuse a noise map). Before the loops start every file
the loops will read is checked — it exists, its header is readable and gives the data's
geometry (a missing file, or a library too small for the requested simulations, fails
there); the data are checked when read (NaN or inf, all zero): one InputError naming the
file either way (``docs/measurement.md``, "Bad input"). The backend of each file is its
``KSZBACK`` card (:mod:`ksztri_infer.measure.map_reader`; a CAR file must lie on the data's
CAR pixels, ``same_grid``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..harmonic import HarmonicBackend
from ..readers import InputError
from .map_reader import read_geometry, read_map

__all__ = ["NoiseLibrary"]


@dataclass
class NoiseLibrary:
    template: str
    native: HarmonicBackend
    geometry: HarmonicBackend
    variants: list
    m: int
    #: the backend of the files: their ``KSZBACK`` card (``header``), or ``flat`` / ``car`` forced
    kind: str = "header"

    def path(self, sim: int, split: int, variant: str) -> Path:
        try:
            return Path(self.template.format(sim=int(sim), split=int(split), variant=variant))
        except (KeyError, IndexError, ValueError) as exc:
            raise ValueError(
                f"sims.noise_files {self.template!r} must use only {{sim}}, {{split}} and {{variant}}"
            ) from exc

    def check(self, n_sims: int) -> None:
        """Every file of simulations 0 … n_sims−1 exists and its header gives the data's
        geometry (one clear error otherwise); the data are not read."""
        for sim in range(n_sims):
            for k in range(self.m):
                for v in self.variants:
                    p = self.path(sim, k, v)
                    if not p.is_file():
                        raise InputError(
                            f"noise simulation {p} does not exist ({n_sims} noise simulations × {self.m} "
                            f"splits × {len(self.variants)} variants are needed)"
                        )
                    self._check_geometry(read_geometry(p, what="noise simulation", kind=self.kind), p)

    def _check_geometry(self, g, p: Path) -> None:
        if not g.same_grid(self.native, rtol=1e-6):
            raise InputError(
                f"noise simulation {p} has geometry {g.shape} at {g.res_arcmin}′, the data have "
                f"{self.native.shape} at {self.native.res_arcmin}′"
            )

    def read(self, sim: int, split: int, variant: str) -> np.ndarray:
        """Harmonic noise map on the analysis grid (InputError naming the file if it is
        unreadable, of another geometry, not finite or zero everywhere)."""
        p = self.path(sim, split, variant)
        g, data = read_map(p, what="noise simulation", kind=self.kind)  # NaN or inf: InputError naming p
        self._check_geometry(g, p)
        if not np.any(data):
            raise InputError(f"noise simulation {p} is zero everywhere")
        return self.native.transfer_harm(self.native.map2harm(data), self.geometry)
