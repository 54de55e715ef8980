"""Isotropic functions on the sphere: radial profiles of ℓ-space filters and per-ℓ sums
of alm products (``docs/sphere.md``, "Sources on the sphere").

* :func:`harm2profile`: b(θ) = Σ_ℓ (2ℓ+1)/(4π) f_ℓ P_ℓ(cos θ), the map of the alms
  f_ℓ Y*_ℓm(n̂₀) at the great-circle distance θ from n̂₀ (pixell ``harm2profile``: a
  Legendre synthesis of the m = 0 alms by ducc0, exact for the band-limited f_ℓ);
* :func:`alm_cross_sum`: Σ_m Re[a_ℓm b*_ℓm] over all 2ℓ+1 values of m per ℓ (pixell
  ``alm2cl`` × (2ℓ+1)), alms in healpy order.
"""

from __future__ import annotations

import numpy as np

__all__ = ["harm2profile", "alm_cross_sum"]


def harm2profile(fl, theta) -> np.ndarray:
    """Σ_ℓ (2ℓ+1)/(4π) f_ℓ P_ℓ(cos θ) at ``theta`` (radians) for the ℓ-indexed ``fl``."""
    from pixell import curvedsky

    return np.asarray(curvedsky.harm2profile(np.asarray(fl, float), np.asarray(theta, float)), float)


def alm_cross_sum(a, b=None) -> np.ndarray:
    """Σ_{m=−ℓ}^{ℓ} Re[a_ℓm b*_ℓm] for ℓ = 0 … lmax (healpy-order alms; b = a by default)."""
    from pixell import curvedsky

    cl = np.asarray(curvedsky.alm2cl(np.asarray(a), None if b is None else np.asarray(b)), float)
    return cl * (2.0 * np.arange(cl.size) + 1.0)
