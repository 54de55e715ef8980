"""Gaussian random fields on the flat-sky grid (conventions: ``docs/conventions.md``)."""

from __future__ import annotations

import numpy as np

from .geometry import FlatSkyGeometry
from .spectra import spectrum_to_grid

__all__ = ["white_harm", "gaussian_harm", "correlated_gaussian_harm"]


def white_harm(geometry: FlatSkyGeometry, rng: np.random.Generator) -> np.ndarray:
    """Harmonic transform of unit-variance white noise, ⟨|n(l)|²⟩ = A · Δ² (C = Δ²)."""
    return geometry.map2harm(rng.standard_normal(geometry.shape))


def _on_grid(geometry: FlatSkyGeometry, cl, name: str) -> np.ndarray:
    cl = np.asarray(cl, dtype=float)
    if not np.all(np.isfinite(cl)) or np.any(cl < 0):
        raise ValueError(f"{name} must be finite and ≥ 0 to draw a Gaussian field")
    if cl.ndim == 2:
        if cl.shape != geometry.hshape:
            raise ValueError(f"2D spectrum {name} has shape {cl.shape}, expected {geometry.hshape}")
        return cl
    if cl.ndim != 1:
        raise ValueError(f"{name} must be a 1D ℓ-indexed array or a 2D half-plane array")
    c = spectrum_to_grid(cl, geometry.lmap)
    c[0, 0] = 0.0  # no monopole
    return c


def gaussian_harm(geometry: FlatSkyGeometry, cl, rng: np.random.Generator, name: str = "cl") -> np.ndarray:
    """Harmonic Gaussian field with power ``cl`` (ℓ-indexed, or a 2D half-plane array).

    Drawn as white noise in real space (so the field is exactly real and periodic),
    coloured by sqrt(C_l / Δ²): unit-variance white noise has ⟨|n(l)|²⟩ = Δ² A. Power
    beyond an ℓ-indexed spectrum's last multipole, and its monopole, are zero.
    ``name`` labels the spectrum in error messages.
    """
    c = _on_grid(geometry, cl, name)
    return white_harm(geometry, rng) * np.sqrt(c / geometry.pixel_area)


def correlated_gaussian_harm(geometry: FlatSkyGeometry, cls: np.ndarray, rng: np.random.Generator):
    """Fields with cross-spectra ``cls[i, j]`` (shape (n, n, nell), ℓ-indexed).

    Uses the Cholesky factor of the n×n spectrum matrix per mode (eigenvalue floor for
    positive semi-definite matrices). Returns a list of n harmonic arrays.
    """
    cls = np.asarray(cls, dtype=float)
    if cls.ndim != 3 or cls.shape[0] != cls.shape[1]:
        raise ValueError(f"cls must have shape (n, n, nell), got {cls.shape}")
    n = cls.shape[0]
    if not np.allclose(cls, np.transpose(cls, (1, 0, 2))):
        raise ValueError("cls must be symmetric in its first two axes")
    ell = np.arange(cls.shape[2])
    # factor per integer ell, then interpolate the factor's entries onto the grid
    mats = np.moveaxis(cls, -1, 0)
    w, v = np.linalg.eigh(mats)
    if np.any(w < -1e-10 * np.abs(w).max(axis=-1, keepdims=True)):
        raise ValueError("cross-spectrum matrix is not positive semi-definite at some ℓ")
    root = v * np.sqrt(np.clip(w, 0, None))[:, None, :]  # C = root root^T
    lgrid = geometry.lmap
    whites = [white_harm(geometry, rng) for _ in range(n)]
    out = []
    for i in range(n):
        acc = np.zeros(geometry.hshape, dtype=complex)
        for k in range(n):
            coef = np.interp(lgrid, ell, root[:, i, k], right=0.0)
            acc += coef * whites[k]
        out.append(acc / np.sqrt(geometry.pixel_area))
    return out
