"""1D spectra on the 2D grid, binned spectra, smoothing and beams.

1D spectra are numpy arrays indexed by integer multipole from 0 (``cl[ell]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.signal import savgol_filter

from ..modes import BinningMethods, binning_setup
from .units import ARCMIN

if TYPE_CHECKING:
    from .geometry import FlatSkyGeometry

__all__ = [
    "check_spectrum",
    "spectrum_to_grid",
    "Binner",
    "CompactBinner",
    "binned_spectrum",
    "smooth_spectrum",
    "smooth_binned",
    "gaussian_beam",
]


def check_spectrum(cl, name: str, lmax: float | None = None, positive_range=None) -> np.ndarray:
    """Validate an ℓ-indexed spectrum and return it as a float array.

    Raises ValueError naming ``name`` if it is not 1D, has NaN/inf, is shorter than
    ``lmax + 1``, or is not strictly positive on ``positive_range = (lmin, lmax)``.
    """
    cl = np.asarray(cl, dtype=float)
    if cl.ndim != 1:
        raise ValueError(f"{name} must be a 1D ℓ-indexed array, got shape {cl.shape}")
    if not np.all(np.isfinite(cl)):
        raise ValueError(f"{name} contains NaN or inf")
    if lmax is not None and cl.size < int(np.ceil(lmax)) + 1:
        raise ValueError(
            f"{name} has {cl.size} multipoles (ℓ ≤ {cl.size - 1}) but ℓ up to "
            f"{int(np.ceil(lmax))} is needed"
        )
    if positive_range is not None:
        lo, hi = int(np.floor(positive_range[0])), int(np.ceil(positive_range[1]))
        seg = cl[lo : hi + 1]
        if np.any(seg <= 0):
            bad = lo + int(np.argmax(seg <= 0))
            raise ValueError(
                f"{name} must be > 0 for {lo} ≤ ℓ ≤ {hi}; found {seg.min():.3g} (at ℓ = {bad})"
            )
    return cl


def spectrum_to_grid(cl: np.ndarray, lgrid: np.ndarray, fill: float | None = 0.0) -> np.ndarray:
    """Linear interpolation of an ℓ-indexed spectrum at the |l| values of ``lgrid``.

    Beyond the last multipole of ``cl`` the value is ``fill`` (None: the last value).
    """
    cl = np.asarray(cl, dtype=float)
    ell = np.arange(cl.size, dtype=float)
    return np.interp(lgrid, ell, cl, right=fill)


@dataclass(frozen=True, eq=False)
class Binner(BinningMethods):
    """Averages of half-plane fields in annuli ``edges[i] ≤ |l| < edges[i+1]``.

    Each half-plane mode is weighted by its multiplicity, so an average is over the
    full plane. ``counts`` are the numbers of full-plane modes per bin. ``mode_mask``
    (boolean half-plane array, e.g. a Fourier-mode mask) leaves modes out of every bin.
    """

    geometry: FlatSkyGeometry
    edges: np.ndarray
    mode_mask: np.ndarray | None = None

    def __post_init__(self):
        for name, value in binning_setup(self.geometry, self.edges, self.mode_mask).items():
            object.__setattr__(self, name, value)

    def on_modes(self, modes) -> CompactBinner:
        """This binning for compact vectors of ``modes`` (a
        :class:`~ksztri_infer.flatsky.compact.CompactModes` of the same geometry): the
        modes outside ``modes`` are outside every bin (bins beyond its disc stay NaN)."""
        hshape = self.geometry.hshape
        in_bins = np.zeros(hshape, dtype=bool)
        in_bins[self._sel] = True
        idx_full = np.full(hshape, -1)
        idx_full[self._sel] = self._idx
        w_full = np.zeros(hshape)
        w_full[self._sel] = self._w
        sel = modes.take(in_bins)
        return CompactBinner(sel, modes.take(idx_full)[sel], modes.take(w_full)[sel], self.counts)


@dataclass(frozen=True, eq=False)
class CompactBinner:
    """:meth:`Binner.bin` for compact vectors (:meth:`Binner.on_modes`): ``sel`` picks the
    compact modes inside a bin, ``idx``/``w`` their bin and multiplicity, ``counts`` the
    full binner's mode counts (the normalisation of every bin)."""

    sel: np.ndarray
    idx: np.ndarray
    w: np.ndarray
    counts: np.ndarray

    def bin(self, values: np.ndarray) -> np.ndarray:
        """Mode-weighted mean of a real compact field in each bin (NaN for empty bins)."""
        s = np.bincount(self.idx, weights=self.w * values[self.sel], minlength=self.counts.size)
        with np.errstate(invalid="ignore", divide="ignore"):
            return s / self.counts


def binned_spectrum(geometry: FlatSkyGeometry, ha, hb=None, edges=None, mode_mask=None):
    """Binned power of harmonic field(s): returns ``(centers, cl, counts)`` (``mode_mask``
    as :class:`Binner`)."""
    if edges is None:
        raise ValueError("edges must be given")
    geometry.check_harm(ha, "ha")
    if hb is not None:
        geometry.check_harm(hb, "hb")
    b = Binner(geometry, edges, mode_mask)
    return b.centers, b.spectrum(ha, hb), b.counts


def smooth_spectrum(cl, window: int = 101, order: int = 2, lmin: int = 0) -> np.ndarray:
    """Savitzky–Golay smoothing of an ℓ-indexed spectrum (scipy ``savgol_filter``).

    Multipoles below ``lmin`` are left as they are (often empty or noisy); the window is
    shrunk to an odd length that fits the smoothed range.
    """
    cl = np.asarray(cl, dtype=float)
    if window < order + 2:
        raise ValueError(f"smoothing window {window} too short for polynomial order {order}")
    out = cl.copy()
    seg = cl[lmin:]
    w = min(int(window), seg.size - (1 - seg.size % 2))
    if w % 2 == 0:
        w -= 1
    if w <= order:
        return out
    out[lmin:] = savgol_filter(seg, w, order, mode="interp")
    return out


def smooth_binned(centres, values, lmax: int, window: int = 301, order: int = 2,
                  log: bool = False) -> np.ndarray:
    """ℓ-indexed (0…lmax) smoothed spectrum from bin averages ``values`` at ``centres``.

    Linear interpolation onto integer ℓ (held constant below the first centre — no modes
    there — and beyond the last), then Savitzky–Golay smoothing of D_ℓ = ℓ(ℓ+1)C_ℓ, which
    is flat for the CMB and quadratic for white noise (a local quadratic fit of C_ℓ itself
    undershoots, even below zero, where it falls as ℓ⁻²). With ``log`` the logarithm of
    the (positive) spectrum is smoothed instead. One linear operator for every element of
    a cross-spectrum matrix keeps the matrix's structure.
    """
    centres = np.asarray(centres, dtype=float)
    values = np.asarray(values, dtype=float)
    if centres.size == 0 or centres.shape != values.shape:
        raise ValueError("centres and values must be non-empty arrays of the same shape")
    ell = np.arange(int(lmax) + 1, dtype=float)
    first = min(int(np.ceil(centres[0])), ell.size - 1)
    if log:
        floor = np.max(np.abs(values)) * 1e-30 + 1e-300
        v = np.interp(ell, centres, np.log(np.maximum(values, floor)))
        out = np.exp(smooth_spectrum(v, window, order))
    else:
        dfac = np.maximum(ell * (ell + 1), 2.0)
        out = smooth_spectrum(dfac * np.interp(ell, centres, values), window, order) / dfac
    out[:first] = out[first]
    return out


def gaussian_beam(fwhm_arcmin: float, lmax: int) -> np.ndarray:
    """Gaussian beam transfer B_ℓ = exp(−ℓ(ℓ+1) σ²/2), σ = FWHM/√(8 ln 2), ℓ = 0..lmax."""
    if not np.isfinite(fwhm_arcmin) or fwhm_arcmin < 0:
        raise ValueError(f"beam FWHM must be ≥ 0 arcmin, got {fwhm_arcmin!r}")
    sigma = fwhm_arcmin * ARCMIN / np.sqrt(8 * np.log(2))
    ell = np.arange(int(lmax) + 1, dtype=float)
    return np.exp(-0.5 * ell * (ell + 1) * sigma**2)
