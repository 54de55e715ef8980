"""Real-space masks (apodized patch boundaries and holes), w_n, and the Fourier-mode mask."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import distance_transform_edt

from .units import ARCMIN

if TYPE_CHECKING:
    from .geometry import FlatSkyGeometry

__all__ = ["apodize", "patch_mask", "wn", "fourier_mask"]


def apodize(mask: np.ndarray, geometry: FlatSkyGeometry, width_arcmin: float) -> np.ndarray:
    """Cosine taper of a binary mask: 0 outside, ½(1 − cos(π d / width)) within ``width``.

    ``d`` is the Euclidean distance (arcmin) from a kept pixel to the nearest masked one.
    """
    m = geometry.check_map(mask, "mask")
    if width_arcmin < 0:
        raise ValueError(f"apodization width must be ≥ 0 arcmin, got {width_arcmin}")
    keep = m > 0.5
    if width_arcmin == 0:
        return keep.astype(float)
    dy, dx = geometry.res_yx
    d = distance_transform_edt(keep, sampling=(dy / ARCMIN, dx / ARCMIN))
    x = np.clip(d / width_arcmin, 0.0, 1.0)
    return np.where(keep, 0.5 * (1 - np.cos(np.pi * x)), 0.0)


def patch_mask(geometry: FlatSkyGeometry, width_arcmin: float, edge_arcmin: float = 0.0,
               holes=None) -> np.ndarray:
    """Apodized mask of the whole patch, zero in a border of ``edge_arcmin`` pixels.

    ``holes`` is an optional list of ``(y_arcmin, x_arcmin, radius_arcmin)`` discs to mask
    (positions from the map's lower-left corner).
    """
    ny, nx = geometry.shape
    dy, dx = (r / ARCMIN for r in geometry.res_yx)
    y = (np.arange(ny) + 0.5) * dy
    x = (np.arange(nx) + 0.5) * dx
    keep = np.ones(geometry.shape, dtype=bool)
    # the outermost pixel ring is always masked so the taper reaches zero at the edge
    ey, ex = max(1, int(round(edge_arcmin / dy))), max(1, int(round(edge_arcmin / dx)))
    keep[:ey, :] = keep[-ey:, :] = False
    keep[:, :ex] = keep[:, -ex:] = False
    for hy, hx, r in holes or []:
        if r <= 0:
            raise ValueError(f"hole radius must be > 0 arcmin, got {r}")
        keep &= ((y[:, None] - hy) ** 2 + (x[None, :] - hx) ** 2) > r**2
    return apodize(keep.astype(float), geometry, width_arcmin)


def wn(mask: np.ndarray, n: int) -> float:
    """w_n = Σ a_i m_i^n / Σ a_i for equal-area pixels (mean of m^n)."""
    m = np.asarray(mask, dtype=float)
    if not np.all(np.isfinite(m)):
        raise ValueError("mask contains NaN or inf")
    return float(np.mean(m**n))


def fourier_mask(geometry: FlatSkyGeometry, lx_cut: float = 90.0, ly_cut: float = 50.0) -> np.ndarray:
    """Boolean half-plane array, False on the modes with |l_x| < lx_cut or |l_y| < ly_cut.

    These are the two stripes of modes removed against scan-synchronous pick-up (ACT
    masks |l_x| < 90 and |l_y| < 50). The mask is symmetric under l → −l.
    """
    if lx_cut < 0 or ly_cut < 0:
        raise ValueError(f"Fourier-mask cuts must be ≥ 0, got lx_cut={lx_cut}, ly_cut={ly_cut}")
    return (np.abs(geometry.lxmap) >= lx_cut) & (np.abs(geometry.lymap) >= ly_cut)
