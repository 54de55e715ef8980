"""Inhomogeneous noise for the data-tuned simulations (``docs/measurement.md``,
"Inhomogeneous noise").

The noise of split i is modelled as n_i(x) = r_i(x) ñ_i(x): ñ_i a stationary Gaussian
field with the measured noise spectrum and r_i(x) a smooth rms modulation with
⟨r_i²⟩ = 1 over the mask (weighted by w²: the measured spectrum is the w2-corrected
power of w·n, which the modulation then leaves unchanged). The local noise variance
comes from the split differences d_i = T_i − T̄ of each variant, which hold no signal
when the signal is common to the splits:

    ⟨d_i²⟩ = σ_i² (1 − 2/m) + S/m²,    Σ_i ⟨d_i²⟩ = S (1 − 1/m),    S = Σ_j σ_j²,

solved for σ_i²(x) after Gaussian smoothing (``fwhm_arcmin``). The data are masked, so
the smoothed d_i² is divided by the smoothed w², where that exceeds ``floor`` times its
maximum; elsewhere (outside the mask, where nothing is measured) r_i = 1.

With per-split inverse-variance maps of the ILC maps (``<variant>/ivar_split<k>.fits``,
1/μK² per pixel, written by ``ksztri ilc`` from ACT's ``*_ivar.fits`` with ``survey.ivar``
and listed in its ``ilc.json``) the local noise variance is given, not measured:
σ_i²(x) = 1/ivar_i(x) (0 where ivar = 0), smoothed by the same Gaussian and normalised,
clipped and set to 1 outside the mask as above (:func:`noise_modulation_from_ivar`).
"""

from __future__ import annotations

import numpy as np

from ..flatsky.geometry import ARCMIN
from ..harmonic import HarmonicBackend

__all__ = ["estimate_noise_modulation", "noise_modulation_from_ivar", "normalised_rms"]


def _smooth(geom: HarmonicBackend, m: np.ndarray, fwhm_arcmin: float) -> np.ndarray:
    """``m`` smoothed by a Gaussian beam of FWHM ``fwhm_arcmin`` (exp(−ℓ²σ²/2))."""
    sigma = fwhm_arcmin * ARCMIN / np.sqrt(8 * np.log(2))
    return geom.harm2map(geom.filter_harm(geom.map2harm(m), lambda ell: np.exp(-0.5 * ell**2 * sigma**2)))


def estimate_noise_modulation(
    geom: HarmonicBackend, splits: dict, mask: np.ndarray, fwhm_arcmin: float = 30.0, floor: float = 0.1
) -> dict:
    """``{variant: array (m, ny, nx)}`` of the rms modulations r_i(x) (module doc).

    ``splits``: harmonic masked split maps ``{variant: [m maps]}`` on ``geom``; ``mask``
    the apodized mask they carry. Needs m ≥ 3 splits.
    """
    if fwhm_arcmin <= 0:
        raise ValueError(f"the smoothing FWHM must be > 0 arcmin, got {fwhm_arcmin}")
    w2map = _smooth(geom, mask**2, fwhm_arcmin)
    inside = w2map > floor * w2map.max()
    weight = mask**2
    out = {}
    for v, hs in splits.items():
        m = len(hs)
        if m < 3:
            raise ValueError(f"inhomogeneous noise needs ≥ 3 splits to separate them, variant {v!r} has {m}")
        maps = [geom.harm2map(h) for h in hs]
        mean = sum(maps) / m
        dd = np.array([_smooth(geom, (x - mean) ** 2, fwhm_arcmin) for x in maps])
        total = dd.sum(axis=0) / (1 - 1 / m)
        var = (dd - total / m**2) / (1 - 2 / m)
        r = np.ones_like(var)
        for i in range(m):
            s2 = np.where(inside, var[i] / np.where(inside, w2map, 1.0), 0.0)
            r[i] = normalised_rms(s2, inside, weight, f"variant {v!r}, split {i}")
        out[v] = r
    return out


def normalised_rms(s2: np.ndarray, inside: np.ndarray, weight: np.ndarray, what: str) -> np.ndarray:
    """r(x) = sqrt(σ²(x)/⟨σ²⟩) inside (clipped to r² ∈ [0.01, 100]), 1 outside, renormalised
    to ⟨r²⟩ = 1 with the mask weight ``weight`` (module doc)."""
    s2 = np.clip(s2, 0.0, None)
    mean_s2 = np.sum(weight * s2) / np.sum(weight * inside)
    if not mean_s2 > 0:
        raise ValueError(f"{what}: no noise measured inside the mask")
    ri2 = np.where(inside, np.clip(s2 / mean_s2, 0.01, 100.0), 1.0)
    # renormalise to ⟨r²⟩ = 1 with the mask weight (the clip moves it slightly)
    ri2 *= np.sum(weight) / np.sum(weight * ri2)
    return np.sqrt(ri2)


def noise_modulation_from_ivar(native: HarmonicBackend, geom: HarmonicBackend, ivars: dict,
                               mask: np.ndarray, fwhm_arcmin: float = 30.0, floor: float = 0.1) -> dict:
    """``{variant: array (m, ny, nx)}`` of r_i(x) on the analysis grid ``geom`` from
    inverse-variance maps ``ivars`` (``{variant: [m maps]}`` of 1/μK² per pixel on the
    maps' own grid ``native``): σ_i² = 1/ivar_i (0 where ivar_i = 0), smoothed on
    ``native``, moved to ``geom`` (harmonic crop) and normalised as the measured variance
    is (module doc); ``mask``: the analysis grid's mask."""
    if fwhm_arcmin <= 0:
        raise ValueError(f"the smoothing FWHM must be > 0 arcmin, got {fwhm_arcmin}")
    sigma = fwhm_arcmin * ARCMIN / np.sqrt(8 * np.log(2))
    w2map = _smooth(geom, mask**2, fwhm_arcmin)
    inside = w2map > floor * w2map.max()
    weight = mask**2
    out = {}
    for v, ivs in ivars.items():
        r = np.ones((len(ivs),) + tuple(geom.shape))
        for i, iv in enumerate(ivs):
            iv = np.asarray(iv, dtype=float)
            var = np.where(iv > 0, 1.0 / np.where(iv > 0, iv, 1.0), 0.0)
            h = native.filter_harm(native.map2harm(var), lambda ell: np.exp(-0.5 * ell**2 * sigma**2))
            s2 = geom.harm2map(h if geom.shape == native.shape else native.transfer_harm(h, geom))
            r[i] = normalised_rms(s2, inside, weight, f"ivar of variant {v!r}, split {i}")
        out[v] = r
    return out


def read_noise_ivars(root, native: HarmonicBackend, variants, n_splits: int, kind: str = "header") -> dict:
    """``{variant: [ivar map of split k]}`` of the ILC folder ``root``
    (``<variant>/ivar_split<k>.fits``, written by ``ksztri ilc`` with ``survey.ivar``):
    every file a finite 2D map ≥ 0 on the maps' grid ``native``, not zero everywhere;
    else one InputError naming it."""
    from pathlib import Path

    from ..readers import InputError
    from .map_reader import read_map

    out = {}
    for v in variants:
        out[v] = []
        for k in range(n_splits):
            path = Path(root) / v / f"ivar_split{k}.fits"
            g, iv = read_map(path, "ILC ivar map", kind)
            if not g.same_grid(native, rtol=1e-6):
                raise InputError(f"ILC ivar map {path} has geometry {g.shape}, the ILC maps {native.shape}")
            if iv.min() < 0 or not np.any(iv > 0):
                raise InputError(f"ILC ivar map {path} must be ≥ 0 and not zero everywhere")
            out[v].append(np.asarray(iv, dtype=float))
    return out
