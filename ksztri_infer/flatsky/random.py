"""Gaussian random fields on the flat-sky grid (conventions: ``docs/conventions.md``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..modes import mix_fields
from .spectra import spectrum_to_grid

if TYPE_CHECKING:
    from .geometry import FlatSkyGeometry

__all__ = ["white_harm", "gaussian_harm", "correlated_gaussian_harm", "CorrelatedFieldFactor"]


def white_harm(geometry: FlatSkyGeometry, rng: np.random.Generator) -> np.ndarray:
    """Harmonic transform of unit-variance white noise, ⟨|n(l)|²⟩ = A · Δ² (C = Δ²).

    Drawn directly on the half plane, with the distribution of ``map2harm`` of a real
    white map (no transform): independent complex Gaussians, except that the l_x = 0
    column (and the Nyquist column for even n_x) is Hermitian, n(−l_y) = n(l_y)*, and real
    at its self-conjugate modes.
    """
    ny, nh = geometry.hshape
    z = rng.standard_normal((ny, 2 * nh)).view(np.complex128)  # ⟨|z|²⟩ = 2
    cols = [0] + ([nh - 1] if geometry.shape[1] % 2 == 0 else [])
    mirror = (-np.arange(ny)) % ny
    for c in cols:  # (z + conj z(−l_y)) / √2 keeps ⟨|z|²⟩ = 2, real where l_y = −l_y
        z[:, c] = (z[:, c] + np.conj(z[mirror, c])) / np.sqrt(2.0)
    z *= np.sqrt(0.5 * ny * geometry.shape[1]) * geometry.pixel_area
    return z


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

    Drawn as the transform of unit-variance white noise (:func:`white_harm`, directly on
    the half plane, so the field is exactly real and periodic), coloured by
    sqrt(C_l / Δ²): such white noise has ⟨|n(l)|²⟩ = Δ² A. Power
    beyond an ℓ-indexed spectrum's last multipole, and its monopole, are zero.
    ``name`` labels the spectrum in error messages.
    """
    c = _on_grid(geometry, cl, name)
    return white_harm(geometry, rng) * np.sqrt(c / geometry.pixel_area)


class CorrelatedFieldFactor:
    """The n×n per-mode factor R of a cross-spectrum matrix, C = R Rᵀ, on a grid.

    ``cls[i, j]`` (shape (n, n, nell), ℓ-indexed) is factored per integer ℓ (eigenvalue
    floor for positive semi-definite matrices) and the factor's entries interpolated onto
    the grid once; :meth:`draw` then costs n white fields and n² products. Build it once
    to draw many realisations of the same spectra.
    """

    def __init__(self, geometry: FlatSkyGeometry, cls: np.ndarray):
        cls = np.asarray(cls, dtype=float)
        if cls.ndim != 3 or cls.shape[0] != cls.shape[1]:
            raise ValueError(f"cls must have shape (n, n, nell), got {cls.shape}")
        if not np.allclose(cls, np.transpose(cls, (1, 0, 2))):
            raise ValueError("cls must be symmetric in its first two axes")
        n = cls.shape[0]
        ell = np.arange(cls.shape[2])
        w, v = np.linalg.eigh(np.moveaxis(cls, -1, 0))
        if np.any(w < -1e-10 * np.abs(w).max(axis=-1, keepdims=True)):
            raise ValueError("cross-spectrum matrix is not positive semi-definite at some ℓ")
        root = v * np.sqrt(np.clip(w, 0, None))[:, None, :]  # C = root root^T
        self.geometry = geometry
        # white fields have C = Δ²: the 1/Δ of the colouring is folded into the factor
        scale = 1.0 / np.sqrt(geometry.pixel_area)
        self.coef = [[scale * np.interp(geometry.lmap, ell, root[:, i, k], right=0.0) for k in range(n)]
                     for i in range(n)]

    def draw(self, rng: np.random.Generator) -> list:
        """n harmonic fields with the factor's cross-spectra."""
        whites = [white_harm(self.geometry, rng) for _ in self.coef]
        return mix_fields(self.coef, whites)


def correlated_gaussian_harm(geometry: FlatSkyGeometry, cls: np.ndarray, rng: np.random.Generator):
    """Fields with cross-spectra ``cls[i, j]`` (shape (n, n, nell), ℓ-indexed).

    One draw of :class:`CorrelatedFieldFactor` (Cholesky-like factor per mode, eigenvalue
    floor for positive semi-definite matrices). Returns a list of n harmonic arrays.
    """
    return CorrelatedFieldFactor(geometry, cls).draw(rng)
