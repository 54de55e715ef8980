"""The harmonic-backend protocol: what every layer needs from a map geometry.

See ``docs/harmonic_backend.md``. The estimators, simulation sets, ILC, matched filters
and spectra talk to a geometry only through :class:`HarmonicBackend`;
:class:`~ksztri_infer.flatsky.geometry.FlatSkyGeometry` implements it (flat-sky FFTs on
the real-FFT half plane), and a second backend (curved sky: CAR maps, spherical-harmonic
transforms, full-sky normalisations by Gauss–Legendre quadrature) implements the same
members instead of branching inside every layer.

Conventions every backend states in these terms (``docs/conventions.md``):

* maps are real arrays of ``shape`` in μK (temperature) with pixel sides in arcmin;
* harmonic arrays have ``hshape``; on the flat grid ``T(l) = Δ² FFT[T]`` (μK·sr) on the
  half plane, and ``C_l = |T(l)|²/A`` with A the patch ``area`` (sr);
* 1D spectra are ℓ-indexed arrays from ℓ = 0 (``cl[ell]``, μK²);
* each harmonic element stands for ``multiplicity`` ∈ {1, 2} modes of the full plane (the
  half plane's mirror l → −l; on the sphere, m and −m); binned averages, mode counts and
  ``integrate`` weight by it.

Depends on numpy and typing only (no other module of the package).
"""

from __future__ import annotations

import inspect
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["HarmonicBackend", "LBinner", "CompactBinning", "ModeSubset", "FieldFactor", "is_backend"]


@runtime_checkable
class HarmonicBackend(Protocol):
    """A map geometry with its harmonic transform (module doc; ``docs/harmonic_backend.md``).

    Grid description
    ----------------
    ``shape``: map array shape; ``hshape``: harmonic array shape; ``res_arcmin``: pixel
    side(s) in arcmin (messages, catalogues); ``area``: A in sr, the normalisation of the
    per-mode power ``C = |T|²/A``; ``lmap``: the multipole |l| of every harmonic element
    (read-only, ``hshape``); ``nyquist``: the largest multipole the grid resolves in every
    direction; ``fundamental``: the multipole step of the harmonic grid along each axis
    (flat: 2π/side for (y, x); a full-sky backend: (1, 1)); ``grid_key`` (a tuple of plain
    values) and ``grid_token`` (a short string) identify the grid in fingerprints and
    cache keys; ``same_grid(other, rtol)``: whether two geometries have the same pixels.
    """

    # ------------------------------------------------------------ description
    @property
    def shape(self) -> tuple: ...

    @property
    def hshape(self) -> tuple: ...

    @property
    def res_arcmin(self) -> Any: ...

    @property
    def area(self) -> float: ...

    @property
    def lmap(self) -> np.ndarray: ...

    @property
    def nyquist(self) -> float: ...

    @property
    def fundamental(self) -> tuple: ...

    @property
    def grid_key(self) -> tuple: ...

    @property
    def grid_token(self) -> str: ...

    def same_grid(self, other, rtol: float = 1e-6) -> bool: ...

    @property
    def kernel_form(self) -> str:
        """How estimator kernels may be written for this backend: ``"cartesian"`` (flat:
        factors and terms may carry monomials l_x^m l_y^n) or ``"casimir"`` (sphere:
        isotropic factors only, L·l₁ = (L² + l₁² − l₂²)/2 with ``Term.lcasimir``)."""
        ...

    @property
    def factor_lmap(self) -> np.ndarray:
        """ℓ of every element of the *factor grid*, where estimator kernel factors' values
        live (flat: the harmonic grid itself, ``lmap``; sphere: ℓ = 0 … lmax, since its
        factors are isotropic: an ℓ-indexed array instead of one value per alm)."""
        ...

    @property
    def casimir(self) -> np.ndarray:
        """The Casimir ℓ² on the factor grid (flat: |l|² per mode; sphere: ℓ(ℓ+1) per ℓ)."""
        ...

    def spectrum_on_factors(self, cl, fill: float | None = 0.0) -> np.ndarray:
        """An ℓ-indexed spectrum (or a callable of ℓ) on the factor grid."""
        ...

    def factors_on_grid(self, values: np.ndarray) -> np.ndarray:
        """Factor-grid values on the harmonic grid (``hshape``; flat: the same array)."""
        ...

    # -------------------------------------------------------------- transforms
    def map2harm(self, m: np.ndarray, check: bool = True) -> np.ndarray:
        """Harmonic transform of a real map (flat: T(l) = Δ² FFT[T], μK·sr). ``check=False``
        skips the shape/finiteness check for maps the package built itself."""
        ...

    def harm2map(self, h: np.ndarray, check: bool = True, overwrite: bool = False) -> np.ndarray:
        """Inverse of :meth:`map2harm` (``overwrite``: ``h`` is a temporary it may destroy)."""
        ...

    def check_map(self, m, name: str = "map") -> np.ndarray:
        """``m`` as an array of ``shape``, or ValueError naming ``name`` (shape, NaN/inf)."""
        ...

    def check_harm(self, h, name: str = "harmonic field") -> np.ndarray:
        """``h`` if it is a finite harmonic array of ``hshape``, else ValueError naming it."""
        ...

    # ------------------------------------------------------ spectra on the grid
    def spectrum_on_grid(self, cl, fill: float | None = 0.0) -> np.ndarray:
        """A 1D ℓ-indexed spectrum evaluated at every harmonic element's ℓ (flat: linear
        interpolation at |l|; ``fill`` beyond its last multipole, None: its last value),
        or a callable of ℓ (vectorised) evaluated there; shape ``hshape``, real."""
        ...

    def filter_harm(self, h: np.ndarray, fl) -> np.ndarray:
        """``h`` multiplied by the 1D filter ``fl`` (ℓ-indexed, 0 beyond its end, or a
        callable of ℓ): a new array."""
        ...

    def power(self, ha: np.ndarray, hb: np.ndarray | None = None) -> np.ndarray:
        """Per-mode (cross-)power Re[a b*]/A (μK² for μK maps): its multiplicity-weighted
        mean over the modes of an ℓ bin is the binned C_ℓ."""
        ...

    def integrate(self, f: np.ndarray) -> float:
        """∫ d²l/(2π)² f(l) of a function given on the harmonic grid (even in l), i.e.
        (1/A) Σ multiplicity · f; on the sphere Σ_ℓ (2ℓ+1)/(4π) f_ℓ."""
        ...

    def smooth_power(self, power: np.ndarray, sigma: float) -> np.ndarray:
        """A per-mode power smoothed over ``sigma`` grid modes (flat: a 2D Gaussian filter,
        periodic in l_y): the data's smooth anisotropic power of the semi-analytic N0."""
        ...

    # ------------------------------------------------------------------ binning
    def binner(self, edges, mode_mask=None) -> LBinner:
        """The binning of modes in ``edges[i] ≤ ℓ < edges[i+1]`` (``mode_mask``: boolean
        harmonic array of the modes kept, e.g. :meth:`fourier_mask`)."""
        ...

    def binned_spectrum(self, ha, hb=None, edges=None, mode_mask=None) -> tuple:
        """``(centres, C_b, counts)``: the cross-power of two harmonic fields binned in ℓ."""
        ...

    def mode_counts(self, edges, mode_mask=None) -> np.ndarray:
        """Modes per ℓ bin (full plane / all m: each element counted with its multiplicity)."""
        ...

    # -------------------------------------------------------------------- masks
    def wn(self, mask: np.ndarray, n: int) -> float:
        """Mask moment w_n = Σ_i a_i m_i^n / Σ_i a_i (a_i the pixel areas; flat: the mean)."""
        ...

    def fourier_mask(self, lx_cut: float = 90.0, ly_cut: float = 50.0) -> np.ndarray:
        """Boolean harmonic array of the modes kept by the scan-synchronous Fourier-mode mask
        (False where |l_x| < lx_cut or |l_y| < ly_cut; ACT: 90 and 50). A CAR backend
        applies it as ACT does, with a 2D FFT of the CAR map (``docs/harmonic_backend.md``)."""
        ...

    # ------------------------------------------------------------ random fields
    def gaussian_harm(self, cl, rng: np.random.Generator, name: str = "cl") -> np.ndarray:
        """A harmonic Gaussian field of power ``cl`` (ℓ-indexed; no monopole) drawn from
        the seeded stream ``rng`` (``ksztri_infer.seeding.stream``)."""
        ...

    def correlated_field_factor(self, cls: np.ndarray) -> FieldFactor:
        """Per-mode factor of the cross-spectra ``cls[i, j]`` (n, n, nell; ℓ-indexed) whose
        ``draw(rng)`` gives n harmonic fields with those cross-spectra."""
        ...

    # --------------------------------------------------------------- resolution
    def resampled(self, lmax_needed: float) -> HarmonicBackend:
        """The same sky on the smallest grid whose Nyquist multipole is ≥ ``lmax_needed``
        (the analysis resolution: lmax + Lmax/2 + band); ``self`` when nothing changes."""
        ...

    def transfer_harm(self, h: np.ndarray, target: HarmonicBackend) -> np.ndarray:
        """Harmonic crop/pad of ``h`` onto ``target`` (a resampling of the same sky)."""
        ...

    # ---------------------------------------------------------- estimator integrals
    def estimator_grid(self, lmax: float, Lmax: float, crop: bool = True) -> HarmonicBackend:
        """The grid a quadratic estimator works on: legs |l| ≤ lmax, outputs L ≤ Lmax
        alias-free (flat: the smallest FFT-friendly grid with Nyquist ≥ lmax + Lmax/2)."""
        ...

    def compact_modes(self, l_cut: float) -> ModeSubset:
        """The modes with ℓ ≤ ``l_cut`` as a compact vector (the low-L outputs)."""
        ...

    def leg_maps(self, factors, field=None, cache=None) -> dict:
        """Real-space maps of ``factor · field`` for each factor key missing from ``cache``
        (factors of :mod:`ksztri_infer.estimator.kernels`); returns ``cache``."""
        ...

    def combine_legs(self, kernel, maps_a: dict, maps_b: dict, modes=None) -> np.ndarray:
        """Σ_t w_t L^{lmono} ∫ d²l/(2π)² p_t(l) a(l) q_t(L−l) b(L−l) from leg maps: the
        estimate's harmonic array (with ``modes``, a :meth:`compact_modes`, only those)."""
        ...

    def kernel_integral(self, kernel) -> np.ndarray:
        """Re ∫ d²l/(2π)² k(l, L − l) on the harmonic grid: the estimators' normalisations,
        responses and N0 (flat: exact FFT convolutions; sphere: Wigner-3j sums by
        Gauss–Legendre quadrature)."""
        ...


class LBinner(Protocol):
    """What :meth:`HarmonicBackend.binner` returns (flat: :class:`~ksztri_infer.flatsky.Binner`).

    ``edges``, ``nbins``, ``centers`` (arithmetic bin centres), ``counts`` (modes per bin),
    ``mode_centers`` (mode-weighted mean ℓ, NaN when empty), ``geometry``; ``bin(field)``:
    mode-weighted mean of a real harmonic field per bin; ``spectrum(ha, hb)``: binned
    power; ``on_modes(modes)``: the same bins for compact vectors of ``modes``.
    """

    geometry: Any
    edges: np.ndarray
    counts: np.ndarray
    mode_centers: np.ndarray

    @property
    def nbins(self) -> int: ...

    @property
    def centers(self) -> np.ndarray: ...

    def bin(self, field2d: np.ndarray) -> np.ndarray: ...

    def spectrum(self, ha: np.ndarray, hb: np.ndarray | None = None) -> np.ndarray: ...

    def on_modes(self, modes) -> CompactBinning: ...


class CompactBinning(Protocol):
    """An :class:`LBinner` restricted to compact vectors: ``bin(values)``."""

    def bin(self, values: np.ndarray) -> np.ndarray: ...


class ModeSubset(Protocol):
    """The modes ℓ ≤ l_cut of a grid as a compact vector (flat: ``CompactModes``)."""

    size: int

    def take(self, harm: np.ndarray) -> np.ndarray: ...

    def expand(self, compact: np.ndarray) -> np.ndarray: ...


class FieldFactor(Protocol):
    """A per-mode factor of a cross-spectrum matrix: ``draw(rng)`` → list of n fields."""

    def draw(self, rng: np.random.Generator) -> list: ...


_MEMBERS = tuple(sorted(
    name for name in vars(HarmonicBackend)
    if not name.startswith("_") and name not in ("register",)
))


def is_backend(obj) -> bool:
    """``isinstance(obj, HarmonicBackend)`` without evaluating properties: every member is
    looked up statically (Python 3.11's protocol check would compute ``lmap`` and others)."""
    for name in _MEMBERS:
        try:
            inspect.getattr_static(obj, name)
        except AttributeError:
            return False
    return True
