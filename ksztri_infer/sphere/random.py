"""Gaussian random alms (``docs/sphere.md``, "Backend (CarGeometry)").

For a real field of power C_ℓ the alms in healpy ordering are independent: a_ℓ0 real
N(0, C_ℓ), and for m > 0 Re a_ℓm and Im a_ℓm each N(0, C_ℓ/2) (a_ℓ,−m = (−1)^m a*_ℓm
implied), so ⟨|a_ℓm|²⟩ = C_ℓ. Drawn from the caller's numpy Generator (the package's
seeded streams, ``ksztri_infer.seeding.stream``), vectorised over all alms.
"""

from __future__ import annotations

import numpy as np

from ..modes import mix_fields
from .alm import nalm

__all__ = ["white_alm", "gaussian_alm", "CorrelatedAlmFactor"]


def white_alm(lmax: int, rng: np.random.Generator) -> np.ndarray:
    """Unit-power alms: a_ℓ0 ~ N(0, 1) real, Re and Im of a_ℓm (m > 0) each ~ N(0, 1/2)."""
    z = rng.standard_normal(2 * nalm(lmax)).view(np.complex128)
    z *= np.sqrt(0.5)
    m0 = z[: lmax + 1]
    m0[:] = m0.real * np.sqrt(2.0)
    return z


def _spectrum(geometry, cl, name: str) -> np.ndarray:
    cl = np.asarray(cl, dtype=float)
    if cl.ndim != 1:
        raise ValueError(f"{name} must be a 1D ℓ-indexed array on the sphere, got shape {cl.shape}")
    if not np.all(np.isfinite(cl)) or np.any(cl < 0):
        raise ValueError(f"{name} must be finite and ≥ 0 to draw a Gaussian field")
    c = geometry.spectrum_on_grid(cl)
    c[0] = 0.0  # the monopole (ℓ = 0, m = 0 is element 0)
    return c


def gaussian_alm(geometry, cl, rng: np.random.Generator, name: str = "cl") -> np.ndarray:
    """Alms of power ``cl`` (ℓ-indexed; zero beyond its end and at ℓ = 0) on ``geometry``."""
    return white_alm(geometry.lmax, rng) * np.sqrt(_spectrum(geometry, cl, name))


class CorrelatedAlmFactor:
    """Per-ℓ factor R of a cross-spectrum matrix, C_ℓ = R_ℓ R_ℓᵀ, spread to the alms.

    ``cls[i, j]`` (n, n, nell; ℓ-indexed) is factored at each ℓ by a symmetric eigen-
    decomposition (a Cholesky factor would fail where C_ℓ is only semi-definite, e.g. at
    ℓ = 0; any factor gives the same statistics), as the flat backend does; :meth:`draw`
    then costs n white alm arrays and n² products. The monopole is zero.
    """

    def __init__(self, geometry, cls: np.ndarray):
        cls = np.asarray(cls, dtype=float)
        if cls.ndim != 3 or cls.shape[0] != cls.shape[1]:
            raise ValueError(f"cls must have shape (n, n, nell), got {cls.shape}")
        if not np.allclose(cls, np.transpose(cls, (1, 0, 2))):
            raise ValueError("cls must be symmetric in its first two axes")
        w, v = np.linalg.eigh(np.moveaxis(cls, -1, 0))
        if np.any(w < -1e-10 * np.abs(w).max(axis=-1, keepdims=True)):
            raise ValueError("cross-spectrum matrix is not positive semi-definite at some ℓ")
        root = v * np.sqrt(np.clip(w, 0, None))[:, None, :]  # (nell, n, n): C = root rootᵀ
        root[0] = 0.0
        n = cls.shape[0]
        self.geometry = geometry
        self.coef = [[geometry.spectrum_on_grid(root[:, i, k]) for k in range(n)] for i in range(n)]

    def draw(self, rng: np.random.Generator) -> list:
        """n alm arrays with the factor's cross-spectra."""
        whites = [white_alm(self.geometry.lmax, rng) for _ in self.coef]
        if len(whites) == 1:  # one field: the product in place (the same numbers, no copy)
            whites[0] *= self.coef[0][0]
            return whites
        return mix_fields(self.coef, whites)
