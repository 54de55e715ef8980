"""Cluster pressure profiles shared by the simulator and the cluster finder (a neutral module).

The Arnaud et al. (2010, A&A 517, A92) universal pressure profile
P(x) ∝ (c x)^−γ [1 + (c x)^α]^{−(β−γ)/α}, x = r/R500, c = 1.177, γ = 0.3081, α = 1.0510,
β = 5.4905, truncated at x = 5. The projected Compton-y profile's 2D transform equals the
3D transform of P (the line of sight crosses the whole truncated sphere):
u(q) = ∫₀⁵ P(x) x² sinc(q x) dx / ∫₀⁵ P(x) x² dx with q = ℓ θ500, so y(l) = Y u(ℓ θ500).
See ``docs/simulator.md`` ("tSZ clusters") and ``docs/preprocess.md`` ("Cluster finding").
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["gnfw_fourier_profile", "GNFW_PARAMS"]

GNFW_PARAMS = dict(c500=1.177, gamma=0.3081, alpha=1.0510, beta=5.4905, x_max=5.0)
_GNFW = GNFW_PARAMS


@lru_cache(maxsize=1)
def _profile_table():
    p = _GNFW
    x = np.linspace(0.0, p["x_max"], 16001)[1:]
    cx = p["c500"] * x
    pres = cx ** (-p["gamma"]) * (1 + cx ** p["alpha"]) ** (-(p["beta"] - p["gamma"]) / p["alpha"])
    w = pres * x**2
    w[-1] *= 0.5  # trapezoid end point (the integrand vanishes at x = 0)
    lnq = np.linspace(np.log(1e-3), np.log(600.0), 900)
    q = np.exp(lnq)
    u = np.concatenate([np.sinc(np.outer(qc, x / np.pi)) @ w for qc in np.array_split(q, 30)])
    u /= np.sum(w)
    du = np.gradient(u, lnq)
    return lnq, u, du


def gnfw_fourier_profile(q, derivative: bool = False) -> np.ndarray:
    """Normalised 2D transform u(q) of the truncated GNFW y profile, u(0) = 1.

    ``q = ℓ θ500`` (θ500 in radians). With ``derivative`` returns du/d ln q instead.
    Zero for q beyond the table (q > 600, far past the resolution of any grid here).
    """
    lnq_t, u_t, du_t = _profile_table()
    q = np.asarray(q, dtype=float)
    lnq = np.log(np.maximum(q, 1e-300))
    table = du_t if derivative else u_t
    left = 0.0 if derivative else 1.0
    return np.interp(lnq, lnq_t, table, left=left, right=0.0)
