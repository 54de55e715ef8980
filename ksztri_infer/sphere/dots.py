"""Full-sky integrals of kernels with dot products, without the Casimir cancellation.

``docs/sphere.md``, "Dot products". A kernel term may carry powers (a, b) of the
rotation-invariant dot products (``Term.dot`` of ``ksztri_infer.estimator.kernels``),

    w [L(L+1)]^c (L·ℓ₁)^a (L·ℓ₂)^b p(ℓ₁) q(ℓ₂),   L·ℓ₁ = ½[L(L+1) + λ₁ − λ₂], λ = ℓ(ℓ+1),

whose 3j-weighted sum I_L = Σ (2ℓ₁+1)(2ℓ₂+1)/(4π) (ℓ₁ ℓ₂ L; 0 0 0)² (…) is wanted. For
a + b ≤ 1 the Casimir expansion is evaluated by spin-0 quadrature (its cancellation costs
a factor ~ℓ/L of precision, harmless). For a + b = 2 it would cost ~(ℓ/L)² — all digits
at L ≲ 5 for ℓ ~ 4000 — so the spin-1 form is used instead: with
½(Λ + λ₁ − λ₂)(ℓ₁ ℓ₂ L; 0 0 0) = √(Λλ₁)(ℓ₁ ℓ₂ L; 1 0 −1) for even ℓ₁ + ℓ₂ + L,

    (2, 0): Λ/2 Σ_i w_i ξ⁰⁰_q [ξ¹¹_{λp} d^L_11 + ξ¹⁻¹_{λp} d^L_1−1]
    (0, 2): the same with p ↔ q
    (1, 1): Λ/2 Σ_i w_i ξ¹⁰_{√λ p} ξ¹⁰_{√λ q} [d^L_1−1 − d^L_11]

(ξ^{1s}_x = Σ_ℓ (2ℓ+1)/(4π) x_ℓ d^ℓ_{1s} at the Gauss–Legendre nodes, w_i their weights
times 2π: :mod:`.quadrature`). Exact to rounding with ``n_nodes`` nodes.
"""

from __future__ import annotations

import numpy as np

from ..modes import dot_monomials
from . import quadrature as q

__all__ = ["dot_kernel_integral_1d"]

def _expand(w, c, dot, p, q_, lam):
    """Casimir expansion of a term of degree ≤ 1 (or 0): spin-0 terms (w, c, p, q)."""
    return [(w * a, c + k, p * lam**i, q_ * lam**j) for (a, k, i, j) in dot_monomials(dot)]


def _degree2(terms, Lmax, lmax, nth):
    """Σ over the degree-2 terms (w, c, dot, p, q) in the spin-1 form (module doc)."""
    theta, wts = q.gl_nodes(q.n_nodes(lmax, lmax, Lmax))
    ell = np.arange(lmax + 1, dtype=float)
    lam = ell * (ell + 1)
    big = np.arange(Lmax + 1, dtype=float)
    casimir = big * (big + 1)
    out = np.zeros(Lmax + 1)
    for w, c, dot, p, q_ in terms:
        if dot == (1, 1):
            s_p = q.spin1_correlations(np.sqrt(lam) * p, theta, nth)[0]
            s_q = q.spin1_correlations(np.sqrt(lam) * q_, theta, nth)[0]
            g11, g1m1 = -s_p * s_q, s_p * s_q
        else:
            two, zero = (p, q_) if dot == (2, 0) else (q_, p)
            _, x11, x1m1 = q.spin1_correlations(lam * two, theta, nth)
            x00 = q.correlation(zero, theta, nth)
            g11, g1m1 = x11 * x00, x1m1 * x00
        out += w * casimir**c * casimir / 2 * q.spin1_project(g11, g1m1, theta, wts, Lmax, nth)
    return out


def dot_kernel_integral_1d(terms, Lmax: int, lmax: int) -> np.ndarray:
    """I_L (L = 0 … Lmax) of terms (weight, lcasimir, (a, b), p_l, q_l), p/q real ℓ-indexed
    arrays (None = 1 on ℓ ≤ ``lmax``), a + b ≤ 2 (module doc)."""
    lmax = int(lmax)
    ell = np.arange(lmax + 1, dtype=float)
    lam = ell * (ell + 1)

    def full(a):
        out = np.zeros(lmax + 1)
        if a is None:
            out[:] = 1.0
        else:
            a = np.asarray(a, dtype=float)[: lmax + 1]
            out[: a.size] = a
        return out

    spin0, spin1 = [], []
    for w, c, dot, p, q_ in terms:
        dot = (int(dot[0]), int(dot[1]))
        if min(dot) < 0 or sum(dot) > 2:
            raise ValueError(f"dot powers {dot}: the sphere backend integrates (L·ℓ₁)^a (L·ℓ₂)^b "
                             "for a + b ≤ 2 only")
        if sum(dot) == 2:
            spin1.append((float(w), int(c), dot, full(p), full(q_)))
        else:
            spin0.extend(_expand(float(w), int(c), dot, full(p), full(q_), lam))
    nth = q.sht_threads()
    out = np.zeros(int(Lmax) + 1)
    if spin0:
        out += q.kernel_integral_1d(spin0, int(Lmax), lmax=lmax, nthreads=nth)
    if spin1:
        out += _degree2(spin1, int(Lmax), lmax, nth)
    return out
