"""The matched filter's noise-plus-background power: binned, smoothed, on the grid.

The map's own power (CMB, noise, undetected foregrounds) is what the matched filter
(:mod:`.matched_filter`, ``docs/preprocess.md`` "Matched filter") divides by. It is binned
in annuli (``geometry.binner``), Savitzky–Golay smoothed on integer ℓ
(:func:`~ksztri_infer.flatsky.spectra.smooth_binned`) and evaluated back on the harmonic
grid (``geometry.spectrum_on_grid``): the harmonic-backend protocol,
``docs/harmonic_backend.md``. Powers are Re[a b*]/A (μK² for maps in μK).
"""

from __future__ import annotations

import numpy as np

from ..flatsky.spectra import smooth_binned
from ..harmonic import HarmonicBackend

__all__ = ["binned_power", "smooth_power_ell", "smooth_power_grid", "measure_noise_power", "noise_cls"]


def binned_power(geometry: HarmonicBackend, ha, hb=None, bin_width: float | None = None,
                 lmin: float = 0.0):
    """Annulus-averaged (cross-)power Re[a b*]/A: returns ``(l_centres, power)``.

    ``bin_width`` defaults to twice the larger fundamental mode. Empty annuli are dropped.
    The annuli start at ``lmin`` (default 0: the first one holds the ℓ = 0 mode, the map's
    mean); modes below it are not binned.
    """
    dl = 2.0 * max(geometry.fundamental) if bin_width is None else float(bin_width)
    if not np.isfinite(dl) or dl <= 0:
        raise ValueError(f"bin_width must be > 0, got {bin_width!r}")
    if not np.isfinite(lmin) or lmin < 0:
        raise ValueError(f"lmin must be ≥ 0, got {lmin!r}")
    b = geometry.binner(np.arange(float(lmin), geometry.lmap.max() + 2 * dl, dl))
    keep = b.counts > 0
    return b.mode_centers[keep], b.spectrum(ha, hb)[keep]


def smooth_power_ell(geometry: HarmonicBackend, centres, power, window: int = 301,
                     log: bool = True) -> np.ndarray:
    """Binned power on integer ℓ (0 … beyond the grid's corner), smoothed by
    :func:`~ksztri_infer.flatsky.spectra.smooth_binned` (log, or as ℓ(ℓ+1)·power)."""
    return smooth_binned(centres, power, int(np.ceil(geometry.lmap.max())) + 2, window, 2, log)


def smooth_power_grid(geometry: HarmonicBackend, centres, power, window: int = 301,
                      log: bool = True) -> np.ndarray:
    """:func:`smooth_power_ell` evaluated on the half-plane |l| grid."""
    cl = smooth_power_ell(geometry, centres, power, window, log)
    return geometry.spectrum_on_grid(cl, fill=None)


def measure_noise_power(geometry: HarmonicBackend, harms, window: int = 301,
                        bin_width: float | None = None, weight_w2: float = 1.0,
                        lmin: float = 0.0) -> np.ndarray:
    """Smoothed auto and cross power of the channels' harmonic maps, ``(n, n, *hshape)``.

    The map's own power is the noise-plus-background of the matched filter (CMB, noise,
    undetected foregrounds). One channel: the log power is smoothed; several: every
    element is smoothed linearly with the same operator (on integer ℓ), so that the
    near-singular CMB-dominated matrices keep their structure, and each ℓ's n×n matrix
    is then made positive definite (eigenvalues floored at 10⁻⁶ of
    the largest) before linear interpolation onto the grid (which keeps it so). The
    result is divided by ``weight_w2`` (the mean of the squared analysis window, w₂).

    ``lmin``: only modes with ℓ ≥ ``lmin`` are binned (the power below the first bin's
    centre is held at its value). The multi-frequency cluster filter passes its own ℓ_min:
    the linear smoothing (its kernel has negative lobes, 301 ℓ wide) of a matrix element
    whose power rises a hundredfold below ℓ_min (the map mean, atmospheric 1/f noise in one
    channel) bends that element, and not the others, up to ~150 above ℓ_min; the matrix then
    loses the CMB's near-rank-one structure there and the filter stops nulling the CMB
    (``docs/preprocess.md``, "Matched filter").
    """
    n = len(harms)
    cls = noise_cls(geometry, harms, window, bin_width, lmin)
    out = np.empty((n, n) + geometry.hshape)
    for i in range(n):
        for j in range(i, n):
            out[i, j] = out[j, i] = geometry.spectrum_on_grid(cls[i, j], fill=None)
    return out / weight_w2


def noise_cls(geometry: HarmonicBackend, harms, window: int = 301, bin_width: float | None = None,
              lmin: float = 0.0, binned=None) -> np.ndarray:
    """The ℓ-indexed part of :func:`measure_noise_power`: ``(n, n, nℓ)`` smoothed auto and
    cross powers on integer ℓ (each ℓ's matrix made positive definite for n > 1), not yet
    divided by w₂ nor spread on the grid — the isotropic filters of the sphere
    (``docs/sphere.md``, "Sources on the sphere") use it as it is. ``binned``: the binned
    power ``(geometry, a, b, bin_width, lmin) → (centres, power)`` (default
    :func:`binned_power`; the sphere passes its per-ℓ one, the same bins)."""
    binned = binned_power if binned is None else binned
    n = len(harms)
    cls = None
    for i in range(n):
        for j in range(i, n):
            c, p = binned(geometry, harms[i], harms[j], bin_width, lmin)
            cl = smooth_power_ell(geometry, c, p, window, log=(n == 1))
            if cls is None:
                cls = np.empty((n, n, cl.size))
            cls[i, j] = cls[j, i] = cl
    if n > 1:
        mats = np.moveaxis(cls, -1, 0)
        w, v = np.linalg.eigh(mats)
        w = np.maximum(w, 1e-6 * w[:, -1:])
        cls = np.moveaxis(np.einsum("lik,lk,ljk->lij", v, w, v), 0, -1)
    return cls
