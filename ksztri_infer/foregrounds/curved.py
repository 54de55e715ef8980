"""The curved-sky parts of a residual's ΔC_L^KK.

``docs/sphere.md``, "Foreground templates on the sphere".

On the flat grid :class:`~.spectra.ComponentK` keeps each realisation's smoothed 2D power
per half-plane mode (anisotropic: the scan's Fourier-mode mask and the patch's shape leave
their mark). On the sphere the backend's smooth power is isotropic (``smooth_power``: the
m-average at each ℓ, Gaussian-smoothed in ℓ), so the powers are kept as what they are, ℓ-
indexed 1D spectra — the form every estimator's ``n0_work`` takes on either backend — and
the Gaussian mean-field draws are alms with those per-ℓ (cross-)spectra
(``correlated_field_factor``) on the analysis grid, masked there like the data.

Units: μK² per ℓ (the pseudo-power divided by w2, w_n = Σ_i a_i m_i^n / 4π).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

__all__ = ["input_grid", "ell_powers", "gaussian_harms"]


def input_grid(pair):
    """The grid the pair's estimators take their maps on (the analysis grid)."""
    est = pair.est["ab"]
    return getattr(est, "primary", est).geometry


def ell_powers(geometry, harms: dict, keys, w2: float, sigma: float) -> dict:
    """``{(a, b): C_ℓ}`` for every key: the m-averaged cross-power of ``harms[a]`` and
    ``harms[b]`` (alms on ``geometry``) divided by w2 and Gaussian-smoothed over ``sigma``
    multipoles (``mode="nearest"``; ``sigma`` = 0: unsmoothed), ℓ = 0 … lmax."""
    out = {}
    for a, b in keys:
        cl = geometry.ell_average(geometry.power(harms[a], harms[b])) / w2
        out[(a, b)] = gaussian_filter1d(cl, float(sigma), mode="nearest") if sigma > 0 else cl
    return out


def gaussian_harms(geometry, powers: dict, variants, keep: tuple, mask, rng) -> dict:
    """``{variant: [alms]}``: jointly Gaussian alms with the per-ℓ cross-spectra ``powers``
    (keys sorted pairs of ``variants``) on ``keep = (lo, hi)`` (zero outside: the residual's
    low-ℓ power is the masked map's mean, which a second masking would leak into the
    filter's range), synthesised, multiplied by ``mask`` and analysed again."""
    n = len(variants)
    nell = min(next(iter(powers.values())).size, int(geometry.lmax) + 1)
    ell = np.arange(nell)
    band = (ell >= keep[0]) & (ell <= keep[1])
    cls = np.zeros((n, n, nell))
    for i, a in enumerate(variants):
        for j, b in enumerate(variants):
            cls[i, j] = np.asarray(powers[tuple(sorted((a, b)))], float)[:nell] * band
    draws = geometry.correlated_field_factor(cls).draw(rng)
    return {v: [geometry.map2harm(geometry.harm2map(h) * mask)] for v, h in zip(variants, draws)}
