"""The harmonic-backend methods of :class:`~ksztri_infer.flatsky.geometry.FlatSkyGeometry`.

:class:`FlatHarmonicMethods` is the part of the flat-sky geometry that implements the
protocol :class:`ksztri_infer.harmonic.HarmonicBackend` (``docs/harmonic_backend.md``)
beyond the transforms and grids of ``geometry.py``: thin delegations to the flatsky
functions (:mod:`.spectra`, :mod:`.masks`, :mod:`.random`, :mod:`.compact`,
:mod:`.convolution`), so a layer written against the protocol does exactly the
arithmetic it did when it called those functions itself.

Conventions (``docs/conventions.md``): harmonic arrays on the real-FFT half plane, shape
``(ny, nx//2 + 1)``, ``T(l) = Δ² FFT[T]``, ``C_l = |T(l)|²/A``; 1D spectra are
ℓ-indexed arrays (``cl[ell]``, μK² for temperature); angles in arcmin.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from . import compact, convolution, masks, random, spectra

__all__ = ["FlatHarmonicMethods"]


class FlatHarmonicMethods:
    """Mixin of the protocol methods; the class using it provides ``shape``, ``hshape``,
    ``res_yx``, ``lmap``, ``nyquist``, ``resampled`` and the transforms."""

    # ---------------------------------------------------------- identification
    @property
    def grid_key(self) -> tuple:
        """``(shape, (dy, dx) in rad)``: plain values identifying the grid (fingerprints)."""
        return (self.shape, self.res_yx)

    @property
    def grid_token(self) -> str:
        """``"NYxNX@dy,dx"`` (pixel sides in rad, 12 significant digits), for fingerprints."""
        dy, dx = self.res_yx
        return f"{self.shape[0]}x{self.shape[1]}@{dy:.12g},{dx:.12g}"

    def same_grid(self, other, rtol: float = 1e-6) -> bool:
        """Whether ``other`` is a flat grid of the same shape and pixel sides (within rtol)."""
        res = getattr(other, "res_yx", None)
        return (res is not None and tuple(other.shape) == self.shape
                and bool(np.allclose(self.res_yx, res, rtol=rtol)))

    #: estimator kernels may carry Cartesian monomials (``docs/harmonic_backend.md``)
    kernel_form = "cartesian"

    @property
    def casimir(self) -> np.ndarray:
        """|l|² of every half-plane mode (the flat Casimir; ``Term.lcasimir`` powers of it)."""
        return self.lmap ** 2

    @property
    def factor_lmap(self) -> np.ndarray:
        """Kernel factors live on the half plane itself (they may be anisotropic): ``lmap``."""
        return self.lmap

    def spectrum_on_factors(self, cl, fill: float | None = 0.0) -> np.ndarray:
        """An ℓ-indexed spectrum on the factor grid: :meth:`spectrum_on_grid`."""
        return self.spectrum_on_grid(cl, fill)

    def factors_on_grid(self, values: np.ndarray) -> np.ndarray:
        """Factor-grid values on the harmonic grid: the same array."""
        return values

    # ------------------------------------------------------ spectra on the grid
    def spectrum_on_grid(self, cl, fill: float | None = 0.0) -> np.ndarray:
        """An ℓ-indexed spectrum at every mode's |l| (linear interpolation; ``fill`` beyond
        its last multipole, None: its last value), or a callable of |l| evaluated there."""
        if callable(cl):
            return cl(self.lmap)
        return spectra.spectrum_to_grid(cl, self.lmap, fill)

    def filter_harm(self, h: np.ndarray, fl) -> np.ndarray:
        """``h · F(|l|)`` (a new array) for an ℓ-indexed ``fl`` (0 beyond its end) or a
        callable of |l| (e.g. a Gaussian beam)."""
        return h * self.spectrum_on_grid(fl)

    def smooth_power(self, power: np.ndarray, sigma: float) -> np.ndarray:
        """A 2D half-plane power Gaussian-smoothed over ``sigma`` grid modes: wrapped along
        l_y (periodic rows), nearest at the l_x = 0 and Nyquist columns."""
        return gaussian_filter(power, sigma, mode=("wrap", "nearest"))

    # ------------------------------------------------------------------ binning
    def binner(self, edges, mode_mask=None) -> spectra.Binner:
        """:class:`~.spectra.Binner` of annuli ``edges[i] ≤ |l| < edges[i+1]`` (``mode_mask``:
        boolean half-plane array of the modes kept)."""
        return spectra.Binner(self, edges, mode_mask)

    def binned_spectrum(self, ha, hb=None, edges=None, mode_mask=None):
        """``(centres, C_b, counts)``: the binned power Re[a b*]/A of harmonic fields."""
        return spectra.binned_spectrum(self, ha, hb, edges, mode_mask)

    def mode_counts(self, edges, mode_mask=None) -> np.ndarray:
        """Full-plane modes per bin (each half-plane mode counted with its multiplicity)."""
        return self.binner(edges, mode_mask).counts

    # -------------------------------------------------------------------- masks
    def wn(self, mask: np.ndarray, n: int) -> float:
        """w_n = mean of mask^n over the (equal-area) pixels."""
        return masks.wn(mask, n)

    def fourier_mask(self, lx_cut: float = 90.0, ly_cut: float = 50.0) -> np.ndarray:
        """Boolean half-plane array, False where |l_x| < lx_cut or |l_y| < ly_cut."""
        return masks.fourier_mask(self, lx_cut, ly_cut)

    # ------------------------------------------------------------ random fields
    def gaussian_harm(self, cl, rng: np.random.Generator, name: str = "cl") -> np.ndarray:
        """Harmonic Gaussian field of power ``cl`` (ℓ-indexed, or a 2D half-plane array)."""
        return random.gaussian_harm(self, cl, rng, name)

    def correlated_field_factor(self, cls: np.ndarray) -> random.CorrelatedFieldFactor:
        """Per-mode factor of the cross-spectra ``cls`` (n, n, nell); ``.draw(rng)`` gives n
        harmonic fields with those cross-spectra."""
        return random.CorrelatedFieldFactor(self, cls)

    # --------------------------------------------------------------- estimators
    def estimator_grid(self, lmax: float, Lmax: float, crop: bool = True):
        """The grid an estimator multiplies its leg maps on: holds |l| ≤ lmax and leaves
        L ≤ Lmax free of aliasing (Nyquist ≥ lmax + Lmax/2). ``crop``: the smallest such
        FFT-friendly grid of the same patch; else this grid when it suffices."""
        need = lmax + 0.5 * Lmax
        if crop:
            return self.resampled(need)
        return self if self.nyquist >= need else self.resampled(need)

    def compact_modes(self, l_cut: float) -> compact.CompactModes:
        """The modes |l| ≤ ``l_cut`` as a compact vector (:class:`~.compact.CompactModes`)."""
        return compact.CompactModes(self, l_cut)

    def leg_maps(self, factors, field=None, cache=None) -> dict:
        """Real-space maps of ``factor · field`` per distinct factor key (one inverse FFT
        each), added to ``cache``."""
        return convolution.leg_maps(self, factors, field, cache)

    def combine_legs(self, kernel, maps_a: dict, maps_b: dict, modes=None) -> np.ndarray:
        """Σ_t w_t L^{lmono} FT[p_t(x) q_t(x)] from leg maps (``modes``: only those, compact)."""
        return convolution.combine(self, kernel, maps_a, maps_b, modes)

    def kernel_integral(self, kernel) -> np.ndarray:
        """Re ∫ d²l/(2π)² k(l, L − l) on the half plane: exact FFT convolutions."""
        return convolution.integrate(self, kernel)
