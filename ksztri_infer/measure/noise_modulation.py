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
"""

from __future__ import annotations

import numpy as np

from ..flatsky.geometry import ARCMIN
from ..harmonic import HarmonicBackend

__all__ = ["estimate_noise_modulation"]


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
            s2 = np.clip(s2, 0.0, None)
            mean_s2 = np.sum(weight * s2) / np.sum(weight * inside)
            if not mean_s2 > 0:
                raise ValueError(f"variant {v!r}, split {i}: no noise measured inside the mask")
            ri2 = np.where(inside, np.clip(s2 / mean_s2, 0.01, 100.0), 1.0)
            # renormalise to ⟨r²⟩ = 1 with the mask weight (the clip moves it slightly)
            ri2 *= np.sum(weight) / np.sum(weight * ri2)
            r[i] = np.sqrt(ri2)
        out[v] = r
    return out
