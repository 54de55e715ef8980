"""The harmonic-backend methods of :class:`~ksztri_infer.sphere.geometry.CarGeometry`.

:class:`SphereHarmonicMethods` is the part of the protocol
:class:`ksztri_infer.harmonic.HarmonicBackend` beyond the grids and transforms of
``geometry.py`` (``docs/harmonic_backend.md``; conventions: ``docs/sphere.md``, "Backend
(CarGeometry)"): spectra on the alm grid, power and integrals, binning (:mod:`.binning`),
mask moments, Gaussian fields (:mod:`.random`) and the estimators' legs and kernel
integrals (:mod:`.legs`). 1D spectra are ℓ-indexed arrays (``cl[ell]``, μK²).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from . import binning, legs, random

__all__ = ["SphereHarmonicMethods", "on_alms"]


def on_alms(cl, ell: np.ndarray, fill: float | None = 0.0) -> np.ndarray:
    """``cl[ℓ]`` at every integer ℓ of ``ell`` (``fill`` beyond its end; None: its last value)."""
    cl = np.asarray(cl, dtype=float)
    if cl.ndim != 1 or cl.size == 0:
        raise ValueError(f"an ℓ-indexed spectrum must be a non-empty 1D array, got shape {cl.shape}")
    idx = ell.astype(np.int64)
    inside = idx < cl.size
    out = np.full(idx.shape, cl[-1] if fill is None else float(fill))
    out[inside] = cl[idx[inside]]
    return out


class SphereHarmonicMethods:
    """Mixin of the protocol methods; the class provides ``lmax``, ``lmap``, ``multiplicity``,
    ``hshape``, ``pixel_areas`` and the transforms."""

    # ------------------------------------------------------ spectra on the grid
    def spectrum_on_grid(self, cl, fill: float | None = 0.0) -> np.ndarray:
        """An ℓ-indexed spectrum at every alm's ℓ (its value at that integer ℓ; ``fill``
        beyond its last multipole, None: its last value), or a callable of ℓ evaluated there."""
        if callable(cl):
            return cl(self.lmap)
        return on_alms(cl, self.lmap, fill)

    def filter_harm(self, h: np.ndarray, fl) -> np.ndarray:
        """``h · F_ℓ`` (a new array) for an ℓ-indexed ``fl`` (0 beyond its end) or a callable."""
        return h * self.spectrum_on_grid(fl)

    def power(self, ha: np.ndarray, hb: np.ndarray | None = None) -> np.ndarray:
        """Per-mode cross-power Re[a b*] (μK² for μK maps; A = 1 per mode)."""
        hb = ha if hb is None else hb
        return (ha * np.conj(hb)).real

    def integrate(self, f: np.ndarray) -> float:
        """Σ multiplicity · f / (4π) = Σ_ℓ (2ℓ+1)/(4π) f_ℓ for isotropic f (the full-sky
        "∫ d²l/(2π)²")."""
        return float(np.sum(self.multiplicity * f) / (4 * np.pi))

    def ell_average(self, f: np.ndarray) -> np.ndarray:
        """The multiplicity-weighted mean over m of an alm-grid field per ℓ (ℓ = 0 … lmax)."""
        ell = self.lmap.astype(np.int64)
        s = np.bincount(ell, weights=self.multiplicity * f, minlength=self.lmax + 1)
        return s / (2.0 * np.arange(self.lmax + 1) + 1.0)

    def smooth_power(self, power: np.ndarray, sigma: float) -> np.ndarray:
        """A per-mode power averaged over m at each ℓ, Gaussian-smoothed in ℓ over ``sigma``
        multipoles (scipy ``gaussian_filter1d``, nearest at the ends) and spread to every m:
        the isotropic smooth data power of the semi-analytic N0 (``docs/sphere.md``).
        ``sigma`` = 0 leaves ``power`` as it is (a copy), as on the flat grid."""
        if sigma <= 0:
            return np.array(power, dtype=float, copy=True)
        pl = gaussian_filter1d(self.ell_average(power), float(sigma), mode="nearest")
        return pl[self.lmap.astype(np.int64)]

    # ------------------------------------------------------------------ binning
    def binner(self, edges, mode_mask=None) -> binning.AlmBinner:
        """:class:`~.binning.AlmBinner` of ``edges[i] ≤ ℓ < edges[i+1]`` (``mode_mask``:
        boolean alm array of the modes kept)."""
        return binning.AlmBinner(self, edges, mode_mask)

    def binned_spectrum(self, ha, hb=None, edges=None, mode_mask=None):
        """``(centres, C_b, counts)``: the binned cross-power Re[a b*] of two alm arrays."""
        if edges is None:
            raise ValueError("edges must be given")
        self.check_harm(ha, "ha")
        if hb is not None:
            self.check_harm(hb, "hb")
        b = self.binner(edges, mode_mask)
        return b.centers, b.spectrum(ha, hb), b.counts

    def mode_counts(self, edges, mode_mask=None) -> np.ndarray:
        """Modes per bin: Σ_ℓ (2ℓ+1) over the bin (each alm counted with its multiplicity)."""
        return self.binner(edges, mode_mask).counts

    def compact_modes(self, l_cut: float) -> binning.AlmModes:
        """The alms with ℓ ≤ ``l_cut`` as a compact vector (:class:`~.binning.AlmModes`)."""
        return binning.AlmModes(self, l_cut)

    # -------------------------------------------------------------------- masks
    def wn(self, mask: np.ndarray, n: int) -> float:
        """w_n = Σ_i a_i m_i^n / (4π) (a_i the pixel areas; the sky outside the footprint
        counts as mask 0, so pseudo-C_ℓ ≈ w2 C_ℓ)."""
        mask = np.asarray(self.check_map(mask, "mask"), dtype=float)
        return float(np.sum(np.asarray(self.pixel_areas()) * mask**n) / (4 * np.pi))

    # ------------------------------------------------------------ random fields
    def gaussian_harm(self, cl, rng: np.random.Generator, name: str = "cl") -> np.ndarray:
        """Alms of a Gaussian field of power ``cl`` (ℓ-indexed; no monopole), :mod:`.random`."""
        return random.gaussian_alm(self, cl, rng, name)

    def correlated_field_factor(self, cls: np.ndarray) -> random.CorrelatedAlmFactor:
        """Per-ℓ factor of the cross-spectra ``cls`` (n, n, nell); ``.draw(rng)`` → n alm arrays."""
        return random.CorrelatedAlmFactor(self, cls)

    # --------------------------------------------------------------- estimators
    def leg_maps(self, factors, field=None, cache=None) -> dict:
        """Maps of ``factor · field`` per factor key missing from ``cache`` (:mod:`.legs`)."""
        return legs.leg_maps(self, factors, field, cache)

    def combine_legs(self, kernel, maps_a: dict, maps_b: dict, modes=None) -> np.ndarray:
        """Σ_t w_t [L(L+1)]^{c_t} ∫ Y*_LM p_t q_t dΩ from leg maps (:mod:`.legs`)."""
        return legs.combine_legs(self, kernel, maps_a, maps_b, modes)

    def kernel_integral(self, kernel) -> np.ndarray:
        """Σ_{ℓ₁ℓ₂} (2ℓ₁+1)(2ℓ₂+1)/(4π) (ℓ₁ ℓ₂ L; 0 0 0)² k(ℓ₁, ℓ₂, L) on the alm grid (real;
        0 beyond ``out_lmax``): Gauss–Legendre quadrature (:mod:`.quadrature`)."""
        return legs.kernel_integral(self, kernel)
