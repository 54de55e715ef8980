"""Instrument noise: white + atmospheric 1/f spectra, hit-count maps, realisations.

Noise power (μK_CMB² sr, ℓ-indexed):

    N_ℓ = w² [1 + (ℓ/ℓ_knee)^α],   w = white level in μK·arcmin converted to μK·rad,

the form of the SO/ACT LAT temperature noise models (Ade et al. 2019 §2; α < 0; ℓ_knee = 0
or α = 0 switches the 1/f part off).

Inhomogeneity: n(x) = ñ(x) / sqrt(h(x)) with ñ a stationary field of power N_ℓ and h a
smooth, positive relative hit-count map normalised so that ⟨1/h⟩ = 1 over the patch: the
quoted white level is the patch-average pixel variance, and the patch-averaged noise
power stays N_ℓ. ``hit_map`` draws h = exp(s g − s²/2) (normalised afterwards), with g a
unit-variance Gaussian field of power ∝ exp(−(ℓ/ℓ_s)²) — large-scale depth variations
of a scan strategy.
"""

from __future__ import annotations

import numpy as np

from ..flatsky import FlatSkyGeometry, spectrum_to_grid
from ..instruments import noise_spectrum
from .random import gaussian_harm

__all__ = ["noise_spectrum", "noise_grid", "hit_map", "noise_map"]


def hit_map(geometry: FlatSkyGeometry, rng: np.random.Generator, scatter: float = 0.3,
            ell_scale: float = 100.0) -> np.ndarray:
    """A smooth relative hit-count map h > 0 with ⟨1/h⟩ = 1 (see module docstring)."""
    if scatter < 0 or ell_scale <= 0:
        raise ValueError(f"need scatter ≥ 0 and ell_scale > 0, got {scatter}, {ell_scale}")
    if scatter == 0:
        return np.ones(geometry.shape)
    shape = np.exp(-((geometry.lmap / ell_scale) ** 2))
    shape[0, 0] = 0.0
    g = geometry.harm2map(gaussian_harm(geometry, shape, rng, "hit-map shape"))
    sd = g.std()
    g = g / sd if sd > 0 else g
    h = np.exp(scatter * g - 0.5 * scatter**2)
    return h * np.mean(1.0 / h)


def noise_grid(geometry: FlatSkyGeometry, nl: np.ndarray) -> np.ndarray:
    """The ℓ-indexed noise power ``nl`` on the half-plane grid (its last value beyond)."""
    return spectrum_to_grid(nl, geometry.lmap, fill=float(nl[-1]))


def noise_map(geometry: FlatSkyGeometry, nl: np.ndarray, rng: np.random.Generator,
              hits: np.ndarray | None = None, nl2d: np.ndarray | None = None) -> np.ndarray:
    """A noise realisation (μK map) of power ``nl``, modulated by 1/sqrt(``hits``).

    ``nl2d``: :func:`noise_grid` of ``nl``, when the caller draws several maps of it.
    """
    if nl2d is None:
        nl2d = noise_grid(geometry, nl)
    white = rng.standard_normal(geometry.shape)
    if np.ptp(nl2d[1:, 1:]) == 0 and nl2d.size > 4:  # pure white: skip two transforms
        m = white * np.sqrt(nl2d[1, 1] / geometry.pixel_area)
    else:
        h = geometry.map2harm(white) * np.sqrt(nl2d / geometry.pixel_area)
        h[0, 0] = 0.0
        m = geometry.harm2map(h)
    del white
    if hits is not None:
        m /= np.sqrt(hits)
    return m
