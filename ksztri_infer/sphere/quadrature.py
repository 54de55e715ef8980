"""Gauss–Legendre quadrature of correlation functions: the exact full-sky kernel integrals.

See ``docs/sphere.md``, "Full-sky normalisations". Every normalisation, response and N0
of a quadratic estimator on the full sky is a sum over two multipoles weighted by the
squared Wigner 3j symbol,

    I_L = Σ_{ℓ₁ℓ₂} (2ℓ₁+1)(2ℓ₂+1)/(4π) (ℓ₁ ℓ₂ L; 0 0 0)² k(ℓ₁, ℓ₂, L),

of a kernel that is a short sum of separable terms k = Σ_t w_t [L(L+1)]^{c_t} p_t(ℓ₁) q_t(ℓ₂).
With P_ℓ₁ P_ℓ₂ = Σ_L (2L+1) (ℓ₁ ℓ₂ L; 0 0 0)² P_L and ∫ P_L P_L' dμ = 2δ/(2L+1), each term is

    Σ_{ℓ₁ℓ₂} (...) p q = 2π ∫_{-1}^{1} dμ ξ_p(μ) ξ_q(μ) P_L(μ),
    ξ_p(μ) = Σ_ℓ (2ℓ+1)/(4π) p_ℓ P_ℓ(μ),

a polynomial integrand of degree ℓmax_p + ℓmax_q + L_max: Gauss–Legendre quadrature with
n = ⌊(ℓmax_p + ℓmax_q + L_max)/2⌋ + 1 nodes is exact (up to rounding). The Legendre sums
(ξ at the nodes, and the projection onto P_L) are ducc0's m = 0 Legendre transforms
(``ducc0.sht.alm2leg``/``leg2alm``), O(ℓmax · n) each: no loop over multipoles.
Threads: env ``KSZTRI_SHT_THREADS`` (default: all cores available to the process).
"""

from __future__ import annotations

import hashlib
from functools import lru_cache

import ducc0
import numpy as np

from ..readers import threads_from_env

__all__ = ["sht_threads", "n_nodes", "gl_nodes", "correlation", "legendre_project", "kernel_integral_1d",
           "spin1_correlations", "spin1_project"]

_M0 = np.zeros(1, dtype=np.uintp)  # mval = mstart = [0]: the m = 0 transforms only
_M1 = np.ones(1, dtype=np.uintp)


def sht_threads() -> int:
    """SHT/Legendre-transform threads: env ``KSZTRI_SHT_THREADS`` (default: all available cores)."""
    return threads_from_env("KSZTRI_SHT_THREADS")


def n_nodes(lmax_p: int, lmax_q: int, Lmax: int) -> int:
    """Gauss–Legendre nodes that integrate ξ_p ξ_q P_L exactly: ⌊(ℓmax_p + ℓmax_q + L_max)/2⌋ + 1."""
    return (int(lmax_p) + int(lmax_q) + int(Lmax)) // 2 + 1


@lru_cache(maxsize=8)
def _nodes(n: int):
    theta = ducc0.misc.GL_thetas(n)
    weights = ducc0.misc.GL_weights(n, 1)  # 2π w_i (the ring weights of one longitude pixel)
    theta.setflags(write=False)
    weights.setflags(write=False)
    return theta, weights


def gl_nodes(n: int):
    """``(theta, weights)`` of the n-point Gauss–Legendre rule in μ = cos θ.

    ``theta`` (radians, ascending) are the colatitudes of the nodes; ``weights`` are
    2π w_i, so Σ_i weights_i g(μ_i) = 2π ∫_{-1}^{1} g dμ for polynomials of degree ≤ 2n − 1.
    Read-only arrays (cached).
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"the number of nodes must be ≥ 1, got {n}")
    return _nodes(n)


def _as_spectrum(f_l, name: str) -> np.ndarray:
    f = np.asarray(f_l, dtype=float)
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f"{name} must be a non-empty 1D ℓ-indexed array, got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError(f"{name} contains NaN or inf")
    return f


def correlation(f_l, theta, nthreads: int | None = None) -> np.ndarray:
    """ξ(μ) = Σ_ℓ (2ℓ+1)/(4π) f_ℓ P_ℓ(μ) at μ = cos ``theta`` (f_ℓ for ℓ = 0 … len − 1).

    One m = 0 Legendre synthesis (``ducc0.sht.alm2leg``). Returns a real array like theta.
    """
    f = _as_spectrum(f_l, "f_l")
    lmax = f.size - 1
    ell = np.arange(lmax + 1, dtype=float)
    alm = (np.sqrt((2 * ell + 1) / (4 * np.pi)) * f).astype(np.complex128)[None, :]
    theta = np.ascontiguousarray(theta, dtype=float)
    leg = ducc0.sht.alm2leg(alm=alm, lmax=lmax, theta=theta, mval=_M0, mstart=_M0,
                            nthreads=sht_threads() if nthreads is None else nthreads)
    return leg[0, :, 0].real.copy()


def legendre_project(g, theta, weights, Lmax: int, nthreads: int | None = None) -> np.ndarray:
    """J_L = Σ_i weights_i g_i P_L(μ_i) for L = 0 … Lmax (with :func:`gl_nodes`' weights,
    2π ∫ g P_L dμ). One m = 0 Legendre analysis (``ducc0.sht.leg2alm``)."""
    Lmax = int(Lmax)
    leg = (np.asarray(g, dtype=float) * np.asarray(weights, dtype=float)).astype(np.complex128)
    theta = np.ascontiguousarray(theta, dtype=float)
    alm = ducc0.sht.leg2alm(leg=leg[None, :, None], lmax=Lmax, theta=theta, mval=_M0, mstart=_M0,
                            nthreads=sht_threads() if nthreads is None else nthreads)
    ell = np.arange(Lmax + 1, dtype=float)
    return alm[0].real * np.sqrt(4 * np.pi / (2 * ell + 1))


def _content_key(a: np.ndarray) -> tuple:
    """Equal arrays (content) share one synthesis."""
    return a.size, hashlib.sha1(np.ascontiguousarray(a).tobytes()).hexdigest()


def _factor_lmax(terms, lmax):
    sizes = [np.asarray(a).size for t in terms for a in t[2:4] if a is not None]
    if lmax is None:
        if not sizes:
            raise ValueError("lmax must be given when every factor is None (= 1)")
        lmax = max(sizes) - 1
    lmax = int(lmax)
    if lmax < 0:
        raise ValueError(f"lmax must be ≥ 0, got {lmax}")
    return lmax


def kernel_integral_1d(terms, Lmax: int, lmax: int | None = None, nthreads: int | None = None) -> np.ndarray:
    """I_L = Σ_t w_t [L(L+1)]^{c_t} Σ_{ℓ₁ℓ₂} (2ℓ₁+1)(2ℓ₂+1)/(4π) (ℓ₁ ℓ₂ L; 0 0 0)² p_t(ℓ₁) q_t(ℓ₂).

    Parameters
    ----------
    terms : iterable of (weight, lcasimir, p_l, q_l)
        ``weight`` a float, ``lcasimir`` an integer c ≥ 0 (the power of L(L+1)), ``p_l`` and
        ``q_l`` real 1D ℓ-indexed arrays (ℓ = 0 … len − 1, zero beyond), or None for the
        constant 1 on 0 ≤ ℓ ≤ ``lmax``.
    Lmax : int
        Largest output multipole; returns I_L for L = 0 … Lmax.
    lmax : int, optional
        Band-limit of the None (= 1) factors; default: the longest array's length − 1.

    Terms are grouped by c: the products ξ_p ξ_q of a group are summed at the nodes and
    projected once (``docs/sphere.md``, "Full-sky normalisations"); each distinct array
    (by content) is synthesised once. Exact up to rounding (:func:`n_nodes` nodes).
    """
    terms = list(terms)
    Lmax = int(Lmax)
    if Lmax < 0:
        raise ValueError(f"Lmax must be ≥ 0, got {Lmax}")
    if not terms:
        return np.zeros(Lmax + 1)
    lmax = _factor_lmax(terms, lmax)
    one = np.ones(lmax + 1)
    arrays, groups = {}, {}
    for w, c, p, q in terms:
        if int(c) != c or c < 0:
            raise ValueError(f"lcasimir must be an integer ≥ 0, got {c!r}")
        keys = []
        for a in (p, q):
            a = _as_spectrum(one if a is None else a, "p_l/q_l")
            key = _content_key(a)
            arrays.setdefault(key, a)
            keys.append(key)
        groups.setdefault(int(c), []).append((float(w), keys[0], keys[1]))
    pair = max(arrays[p].size + arrays[q].size - 2 for g in groups.values() for _, p, q in g)
    theta, weights = gl_nodes(n_nodes(pair, 0, Lmax))
    nth = sht_threads() if nthreads is None else nthreads
    xi = {k: correlation(f, theta, nth) for k, f in arrays.items()}
    casimir = np.arange(Lmax + 1, dtype=float) * np.arange(1, Lmax + 2, dtype=float)
    out = np.zeros(Lmax + 1)
    for c in sorted(groups):
        g = np.zeros_like(theta)
        for w, p, q in groups[c]:
            g += w * xi[p] * xi[q]
        out += casimir**c * legendre_project(g, theta, weights, Lmax, nth)
    return out


# ------------------------------------------------- spin-1 (Wigner d^ℓ_{1s}) correlations
def spin1_correlations(f_l, theta, nthreads: int | None = None):
    """(ξ_10, ξ_11, ξ_1−1)(θ) = Σ_ℓ (2ℓ+1)/(4π) f_ℓ d^ℓ_{1s}(θ) for s = 0, 1, −1 (ℓ ≥ 1 terms).

    Wigner small-d functions at the nodes from ducc0's spin-1 Legendre transforms: spin 1,
    m = 0 gives ±d^ℓ_{10} (the sign is one convention for every array, so products
    ξ_10 ξ'_10 are convention-free); spin 1, m = 1 (a gradient-only input) gives
    −(d_11 − d_1−1)/2 and −i(d_11 + d_1−1)/2. Exact polynomial degrees ≤ ℓmax in μ
    (times sin θ for ξ_10), so :func:`n_nodes` still suffices. ``docs/sphere.md``.
    """
    f = _as_spectrum(f_l, "f_l")
    lmax = max(f.size - 1, 1)
    ell = np.arange(lmax + 1, dtype=float)
    alm = np.zeros((2, lmax + 1), dtype=np.complex128)
    alm[0, : f.size] = np.sqrt((2 * ell[: f.size] + 1) / (4 * np.pi)) * f
    theta = np.ascontiguousarray(theta, dtype=float)
    nth = sht_threads() if nthreads is None else nthreads
    l0 = ducc0.sht.alm2leg(alm=alm, lmax=lmax, theta=theta, spin=1, mval=_M0, mstart=_M0, nthreads=nth)
    l1 = ducc0.sht.alm2leg(alm=alm, lmax=lmax, theta=theta, spin=1, mval=_M1, mstart=_M0, nthreads=nth)
    a, b = l1[0, :, 0], l1[1, :, 0]
    return l0[0, :, 0].real.copy(), -a.real - b.imag, a.real - b.imag


def spin1_project(g11, g1m1, theta, weights, Lmax: int, nthreads: int | None = None) -> np.ndarray:
    """J_L = Σ_i weights_i [g11_i d^L_11(θ_i) + g1m1_i d^L_1−1(θ_i)], L = 0 … Lmax (J_0 = 0).

    One spin-1, m = 1 Legendre analysis (``ducc0.sht.leg2alm``): a real leg pair
    (h0, h1) gives a_L = −(P11[h0] − P1−1[h0])/2 + i(P11[h1] + P1−1[h1])/2 times
    sqrt((2L+1)/4π), so h0 = w(g1m1 − g11), h1 = w(g11 + g1m1) yield Re + Im = J_L.
    """
    Lmax = max(int(Lmax), 1)
    w = np.asarray(weights, dtype=float)
    leg = np.zeros((2, len(w), 1), dtype=np.complex128)
    leg[0, :, 0] = w * (np.asarray(g1m1) - np.asarray(g11))
    leg[1, :, 0] = w * (np.asarray(g11) + np.asarray(g1m1))
    theta = np.ascontiguousarray(theta, dtype=float)
    alm = ducc0.sht.leg2alm(leg=leg, lmax=Lmax, theta=theta, spin=1, mval=_M1, mstart=_M0,
                            nthreads=sht_threads() if nthreads is None else nthreads)
    ell = np.arange(Lmax + 1, dtype=float)
    out = (alm[0].real + alm[0].imag) * np.sqrt(4 * np.pi / (2 * ell + 1))
    out[0] = 0.0
    return out
