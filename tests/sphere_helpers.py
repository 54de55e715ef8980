"""Brute-force Wigner-3j sums for the sphere tests (importable as ``sphere_helpers``).

The closed form of (ℓ₁ ℓ₂ L; 0 0 0)² for J = ℓ₁ + ℓ₂ + L even, g = J/2:

    (3j)² = (J−2ℓ₁)!(J−2ℓ₂)!(J−2L)!/(J+1)! · [g!/((g−ℓ₁)!(g−ℓ₂)!(g−L)!)]²

(zero for J odd or outside the triangle), evaluated with log-gamma, vectorised over (ℓ₁, ℓ₂).
"""

import numpy as np
from scipy.special import gammaln


def threej000_sq(l1, l2, L):
    """(ℓ₁ ℓ₂ L; 0 0 0)² for broadcastable integer arrays."""
    l1, l2, L = np.broadcast_arrays(*(np.asarray(x, dtype=np.int64) for x in (l1, l2, L)))
    J = l1 + l2 + L
    ok = (J % 2 == 0) & (np.abs(l1 - l2) <= L) & (L <= l1 + l2)
    J, g = np.where(ok, J, 0), np.where(ok, J // 2, 0)
    a, b, c = (np.where(ok, x, 0) for x in (l1, l2, L))
    lg = (gammaln(J - 2 * a + 1) + gammaln(J - 2 * b + 1) + gammaln(J - 2 * c + 1) - gammaln(J + 2)
          + 2 * (gammaln(g + 1) - gammaln(g - a + 1) - gammaln(g - b + 1) - gammaln(g - c + 1)))
    return np.where(ok, np.exp(lg), 0.0)


def brute_kernel_sum(kernel, lmax1, lmax2, Lmax):
    """Σ_{ℓ₁ℓ₂} (2ℓ₁+1)(2ℓ₂+1)/(4π) (3j)² kernel(ℓ₁, ℓ₂, L) for L = 0 … Lmax.

    ``kernel(l1, l2, L)`` takes integer arrays l1 (column), l2 (row) and a scalar L.
    """
    l1 = np.arange(lmax1 + 1)[:, None]
    l2 = np.arange(lmax2 + 1)[None, :]
    out = np.zeros(Lmax + 1)
    for L in range(Lmax + 1):  # test code: a loop over L of vectorised (ℓ₁, ℓ₂) sums
        w = (2 * l1 + 1) * (2 * l2 + 1) / (4 * np.pi) * threej000_sq(l1, l2, L)
        out[L] = np.sum(w * kernel(l1, l2, L))
    return out
