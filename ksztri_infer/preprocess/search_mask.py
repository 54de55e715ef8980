"""The analysis mask that ``ksztri sources`` writes: zero where no source was searched for.

``docs/preprocess.md``, "The mask the sources step writes". Sources are detected only in
the *searched* pixels: where the window W (``filter.mask_file``; on CAR maps by default
the folder's own ``mask.fits``) is ≥ ``filter.mask_min``, less the border of
``filter.edge_arcmin`` on non-periodic maps. A source outside them is neither subtracted
nor holed, yet an apodized analysis mask still weights it (at W = 0.3 a 100 mJy source
keeps a third of its ≈ 700 μK peak): its Poisson trispectrum then swamps C^KK. So the
mask written next to the cleaned maps (which ``ksztri ilc`` and ``ksztri measure`` use) is

    M_out = M · R,   R = ½(1 − cos(π d / r)) for d < r, 1 beyond, 0 outside the searched pixels,

with M the folder's ``mask.fits`` (a map of ones when there is none), d the distance of a
searched pixel to the nearest pixel not searched (great-circle on CAR maps, pixell
``distance_transform``; Euclidean on the flat grid) and r = ``filter.mask_apod_arcmin``.
Where every pixel is searched R = 1: the mask is copied unchanged (byte for byte).
"""

from __future__ import annotations

import numpy as np

from ..flatsky import apodize

__all__ = ["searched_taper", "restricted_mask"]


def searched_taper(geometry, searched: np.ndarray, apod_arcmin: float) -> np.ndarray:
    """R of the module doc: the cosine taper of width ``apod_arcmin`` inside the boolean
    ``searched`` pixels (0 outside, 1 deeper than the width; a hard cut for width 0)."""
    searched = np.asarray(searched, dtype=bool)
    if getattr(geometry, "kernel_form", "cartesian") == "casimir":
        from ..sphere.survey import cosine_apodize

        return cosine_apodize(searched, geometry, apod_arcmin / 60.0)
    return apodize(searched.astype(float), geometry, apod_arcmin)


def restricted_mask(geometry, mask: np.ndarray | None, searched: np.ndarray | None,
                    apod_arcmin: float) -> np.ndarray | None:
    """M · R (module doc), or None when every pixel was searched (``searched`` None or all
    True: the folder's mask stands as it is)."""
    if searched is None or np.all(searched):
        return None
    taper = searched_taper(geometry, searched, apod_arcmin)
    return taper if mask is None else np.asarray(mask, dtype=np.float64) * taper
