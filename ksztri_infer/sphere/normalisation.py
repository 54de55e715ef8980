"""Exact full-sky normalisations and Gaussian N0 of the K, lensing and source estimators.

See ``docs/sphere.md``, "Full-sky normalisations" (and ``docs/estimator.md`` for the
flat-sky definitions these are the full-sky analogues of). A quadratic estimator of x from
legs A, B on the sphere is

    x̂_LM = N^x_L Σ_{ℓ₁m₁ℓ₂m₂} G^{LM}_{ℓ₁m₁ℓ₂m₂} g^x(ℓ₁, ℓ₂, L) T^A_ℓ₁m₁ T^B_ℓ₂m₂,
    G = ∫ dn̂ Y*_LM Y_ℓ₁m₁ Y_ℓ₂m₂ (the Gaunt integral),
    1/N^x_L = Σ_{ℓ₁ℓ₂} (2ℓ₁+1)(2ℓ₂+1)/(4π) (ℓ₁ ℓ₂ L; 0 0 0)² g^x f^x,

with g^x the weight kernel and f^x the mode coupling (⟨T_ℓ₁m₁ T_ℓ₂m₂⟩ = Σ G* f x_LM), both
written without the Gaunt factor, as short sums of separable terms
(w, c, p, q) = w [L(L+1)]^c p(ℓ₁) q(ℓ₂) (p, q ℓ-indexed 1D arrays, None = 1). The sums are
Gauss–Legendre quadratures of correlation functions (:mod:`.quadrature`), O(ℓmax²).

Kernels (filters zero outside lmin ≤ ℓ ≤ lmax; u = sqrt(C^pkSZ), λ = ℓ(ℓ+1), Λ = L(L+1)):

* K (``unit`` convention): g = W^A_ℓ₁ W^B_ℓ₂, W^X = u/C^{tot,X}; f = u_ℓ₁ u_ℓ₂.
* source: g = 1/(2 C^A_ℓ₁ C^B_ℓ₂), f = 1.
* lensing φ (Hu–Okamoto TT): f = ½(Λ + λ₁ − λ₂) C_ℓ₁ + ½(Λ + λ₂ − λ₁) C_ℓ₂ (C the
  lensed-gradient spectrum), g = f/(2 C^A_ℓ₁ C^B_ℓ₂).

N_L is returned for L = 0 … Lmax; N_0 is defined for K and the source estimator (the
monopole of the modulation) and is 0 for lensing (f vanishes at L = 0), as is N_L wherever
1/N_L is not positive.
"""

from __future__ import annotations

import numpy as np

from .quadrature import kernel_integral_1d

__all__ = [
    "k_kernels", "source_kernels", "lensing_kernels", "kernel_product", "kernel_swapped",
    "kernel_scaled", "kernel_integral", "quadratic_normalisation", "gaussian_n0",
    "k_normalisation", "source_normalisation", "lensing_normalisation", "k_n0", "lensing_f2_sum",
    "lensing_n0",
]


# ------------------------------------------------------------------ inputs
def _ell_range(lmin, lmax) -> tuple[int, int]:
    for nm, v in (("lmin", lmin), ("lmax", lmax)):
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"{nm} must be a finite multipole ≥ 0, got {v!r}")
    lo, hi = int(np.ceil(lmin)), int(np.floor(lmax))
    if lo >= hi:
        raise ValueError(f"lmin must be < lmax, got lmin={lmin}, lmax={lmax}")
    return lo, hi


def _spectrum(cl, name: str, hi: int, lo: int | None = None) -> np.ndarray:
    """ℓ-indexed spectrum cut to ℓ ≤ hi; with ``lo``, required finite and > 0 on [lo, hi]."""
    a = np.asarray(cl, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1D ℓ-indexed array, got shape {a.shape}")
    if a.size < hi + 1:
        raise ValueError(f"{name} has {a.size} multipoles, needs ℓ up to {hi}")
    a = a[: hi + 1]
    seg = a if lo is None else a[lo:]
    if not np.all(np.isfinite(seg)):
        raise ValueError(f"{name} contains NaN or inf")
    if lo is not None and np.any(seg <= 0):
        raise ValueError(f"{name} must be > 0 on {lo} ≤ ℓ ≤ {hi}")
    return a


def _inv_tot(cl_tot, name, lo, hi) -> np.ndarray:
    """χ_[lo,hi](ℓ)/C^tot_ℓ: the inverse-variance leg filter (1/μK², ℓ = 0 … hi)."""
    c = _spectrum(cl_tot, name, hi, lo)
    out = np.zeros(hi + 1)
    out[lo:] = 1.0 / c[lo:]
    return out


def _legs(cl_tot_a, cl_tot_b, lmin, lmax):
    lo, hi = _ell_range(lmin, lmax)
    ia = _inv_tot(cl_tot_a, "cl_tot_a", lo, hi)
    ib = ia if cl_tot_b is None else _inv_tot(cl_tot_b, "cl_tot_b", lo, hi)
    return lo, hi, ia, ib


# ------------------------------------------------------------ kernel algebra
def _mul(a, b):
    if a is None:
        return b
    if b is None:
        return a
    n = min(a.size, b.size)
    return a[:n] * b[:n]


def kernel_product(k1, k2) -> tuple:
    """The kernel k1 · k2 (all pairs of terms (w, c, p, q))."""
    return tuple((w1 * w2, c1 + c2, _mul(p1, p2), _mul(q1, q2))
                 for w1, c1, p1, q1 in k1 for w2, c2, p2, q2 in k2)


def kernel_swapped(k) -> tuple:
    """k(ℓ₂, ℓ₁, L): the arguments exchanged."""
    return tuple((w, c, q, p) for w, c, p, q in k)


def kernel_scaled(k, left=None, right=None) -> tuple:
    """Every term times left(ℓ₁) right(ℓ₂) (1D arrays or None)."""
    return tuple((w, c, _mul(p, left), _mul(q, right)) for w, c, p, q in k)


def kernel_integral(kernel, Lmax: int, lmax: int) -> np.ndarray:
    """Σ_{ℓ₁ℓ₂} (2ℓ₁+1)(2ℓ₂+1)/(4π) (3j)² k(ℓ₁, ℓ₂, L), L = 0 … Lmax (None factors = 1 on ℓ ≤ lmax)."""
    return kernel_integral_1d(kernel, _check_Lmax(Lmax), lmax=lmax)


def _check_Lmax(Lmax) -> int:
    if not np.isfinite(Lmax) or Lmax < 1 or int(Lmax) != Lmax:
        raise ValueError(f"Lmax must be an integer multipole ≥ 1, got {Lmax!r}")
    return int(Lmax)


def _inverse(integral: np.ndarray, zero_monopole: bool = False) -> np.ndarray:
    out = np.zeros_like(integral)
    ok = integral > 0
    if zero_monopole:
        ok[0] = False
    out[ok] = 1.0 / integral[ok]
    return out


# ------------------------------------------------------------------ kernels
def k_kernels(cl_pksz, cl_tot_a, cl_tot_b, lmin, lmax):
    """(weight, coupling) of the K estimator: g = W^A_ℓ₁ W^B_ℓ₂, f = u_ℓ₁ u_ℓ₂ (module doc)."""
    lo, hi, ia, ib = _legs(cl_tot_a, cl_tot_b, lmin, lmax)
    pk = _spectrum(cl_pksz, "cl_pksz", hi)
    if np.any(pk < 0):
        raise ValueError("cl_pksz must be ≥ 0")
    if not np.any(pk[lo:] > 0):
        raise ValueError(f"cl_pksz is zero everywhere in [{lmin}, {lmax}]")
    u = np.sqrt(pk)
    wa = u * ia
    wb = wa if cl_tot_b is None else u * ib
    return ((1.0, 0, wa, wb),), ((1.0, 0, u, u),)


def source_kernels(cl_tot_a, cl_tot_b, lmin, lmax):
    """(weight, coupling) of the source estimator: g = 1/(2 C^A C^B), f = 1."""
    _, _, ia, ib = _legs(cl_tot_a, cl_tot_b, lmin, lmax)
    return ((0.5, 0, ia, ib),), ((1.0, 0, None, None),)


def lensing_kernels(cl_grad, cl_tot_a, cl_tot_b, lmin, lmax):
    """(weight, coupling) of the Hu–Okamoto TT φ estimator in Casimir form (module doc).

    f = ½Λ C₁ + ½Λ C₂ + ½ λ₁C₁ − ½ C₁λ₂ − ½ λ₁C₂ + ½ λ₂C₂ (six separable terms), and
    g = f/(2 C^A₁ C^B₂).
    """
    lo, hi, ia, ib = _legs(cl_tot_a, cl_tot_b, lmin, lmax)
    c = _spectrum(cl_grad, "cl_grad", hi)
    ell = np.arange(hi + 1, dtype=float)
    lam = ell * (ell + 1)
    lc = lam * c
    f = ((0.5, 1, c, None), (0.5, 1, None, c), (0.5, 0, lc, None),
         (-0.5, 0, c, lam), (-0.5, 0, lam, c), (0.5, 0, None, lc))
    g = tuple((0.5 * w, k, _mul(p, ia), _mul(q, ib)) for w, k, p, q in f)
    return g, f


def quadratic_normalisation(weight, coupling, Lmax, lmax, zero_monopole: bool = False) -> np.ndarray:
    """N_L = 1/Σ (2ℓ₁+1)(2ℓ₂+1)/(4π) (3j)² g f, L = 0 … Lmax (0 where the sum is ≤ 0)."""
    return _inverse(kernel_integral(kernel_product(weight, coupling), Lmax, lmax), zero_monopole)


def gaussian_n0(weight_ab, weight_cd, Lmax, lmax, *, cl_ac, cl_bd, cl_ad, cl_bc, norm_ab, norm_cd):
    """Gaussian N0 of ⟨x̂^{AB}_LM ŷ^{CD*}_LM⟩ for any legs (1D arrays throughout):

        N0_L = N^{AB}_L N^{CD}_L Σ (2ℓ₁+1)(2ℓ₂+1)/(4π) (3j)² g^{AB}(ℓ₁,ℓ₂)
               [g^{CD}(ℓ₁,ℓ₂) C^{AC}_ℓ₁ C^{BD}_ℓ₂ + g^{CD}(ℓ₂,ℓ₁) C^{AD}_ℓ₁ C^{BC}_ℓ₂],

    ``weight_*`` kernels as :func:`k_kernels` returns them, ``cl_*`` the true leg
    cross-spectra (μK², ℓ-indexed), ``norm_*`` the estimators' N_L (L = 0 … Lmax).
    """
    Lmax = _check_Lmax(Lmax)
    s = {k: _spectrum(v, f"cl_{k}", lmax) for k, v in
         (("ac", cl_ac), ("bd", cl_bd), ("ad", cl_ad), ("bc", cl_bc))}
    direct = kernel_product(weight_ab, kernel_scaled(weight_cd, s["ac"], s["bd"]))
    cross = kernel_product(weight_ab, kernel_scaled(kernel_swapped(weight_cd), s["ad"], s["bc"]))
    cov = kernel_integral(direct + cross, Lmax, lmax)
    return np.asarray(norm_ab)[: Lmax + 1] * np.asarray(norm_cd)[: Lmax + 1] * cov


# ------------------------------------------------------------ public shortcuts
def k_normalisation(cl_pksz, cl_tot_a, cl_tot_b, lmin, lmax, Lmax) -> np.ndarray:
    """``unit``-convention N_L of K (L = 0 … Lmax; ``docs/sphere.md``, "Full-sky normalisations"):

        K_LM = N_L ∫ dn̂ Y*_LM (W^A T^A)(W^B T^B),  W^X_ℓ = u_ℓ/C^{tot,X}_ℓ on lmin ≤ ℓ ≤ lmax,
        1/N_L = Σ (2ℓ₁+1)(2ℓ₂+1)/(4π) (ℓ₁ ℓ₂ L; 0 0 0)² W^A_ℓ₁ W^B_ℓ₂ u_ℓ₁ u_ℓ₂,

    u = sqrt(C^pkSZ) (μK), C^tot in μK² (ℓ-indexed; ``cl_tot_b`` None = leg A's). K is
    dimensionless; N_0 (the monopole) is included.
    """
    g, f = k_kernels(cl_pksz, cl_tot_a, cl_tot_b, lmin, lmax)
    return quadratic_normalisation(g, f, Lmax, int(np.floor(lmax)))


def source_normalisation(cl_tot_a, cl_tot_b, lmin, lmax, Lmax) -> np.ndarray:
    """N_L of the unit-response source estimator (f = 1, g = 1/(2 C^A C^B)), L = 0 … Lmax:
    1/Σ (2ℓ₁+1)(2ℓ₂+1)/(4π) (3j)² /(2 C^A_ℓ₁ C^B_ℓ₂) (μK⁴; C^tot in μK²)."""
    g, f = source_kernels(cl_tot_a, cl_tot_b, lmin, lmax)
    return quadratic_normalisation(g, f, Lmax, int(np.floor(lmax)))


def lensing_f2_sum(cl_grad, a_l, b_l, Lmax) -> np.ndarray:
    """Σ_{ℓ₁ℓ₂} (2ℓ₁+1)(2ℓ₂+1)/(4π) (ℓ₁ ℓ₂ L; 0 0 0)² f^φ(ℓ₁, ℓ₂, L)² a_ℓ₁ b_ℓ₂, L = 0 … Lmax.

    f^φ of :func:`lensing_kernels` (C = ``cl_grad``); ``a_l``, ``b_l`` ℓ-indexed 1D arrays
    (zero outside the filter range: they set the band-limit). Spin-1 form, free of the
    Casimir expansion's cancellation at L ≪ ℓ (``docs/sphere.md``): with
    ½(Λ + λ₁ − λ₂)(ℓ₁ ℓ₂ L; 0 0 0) = sqrt(Λλ₁)(ℓ₁ ℓ₂ L; 1 0 −1) for even ℓ₁ + ℓ₂ + L, and
    p = λC²a, i = a, s = sqrt(λ) C a (likewise for b),

        Σ = Λ/2 Σ_i w_i {[ξ^{pa}_11 ξ^{ib}_00 + ξ^{ia}_00 ξ^{pb}_11 − 2 ξ^{sa}_10 ξ^{sb}_10] d^L_11
                       + [ξ^{pa}_1−1 ξ^{ib}_00 + ξ^{ia}_00 ξ^{pb}_1−1 + 2 ξ^{sa}_10 ξ^{sb}_10] d^L_1−1}

    (w_i = 2π × the Gauss–Legendre weights, ξ^x_{1s} = Σ (2ℓ+1)/(4π) x_ℓ d^ℓ_{1s}).
    """
    from . import quadrature as q

    Lmax = _check_Lmax(Lmax)
    a = _spectrum(a_l, "a_l", np.asarray(a_l).size - 1)
    b = _spectrum(b_l, "b_l", np.asarray(b_l).size - 1)
    hi = max(a.size, b.size) - 1
    c = _spectrum(cl_grad, "cl_grad", hi)
    ell = np.arange(hi + 1, dtype=float)
    lam = ell * (ell + 1)
    theta, w = q.gl_nodes(q.n_nodes(hi, hi, Lmax))
    nth = q.sht_threads()
    legs = []
    for x in (a,) if b is a else (a, b):
        n = x.size
        s10, _, _ = q.spin1_correlations(np.sqrt(lam[:n]) * c[:n] * x, theta, nth)
        _, p11, p1m1 = q.spin1_correlations(lam[:n] * c[:n] ** 2 * x, theta, nth)
        legs.append((q.correlation(x, theta, nth), s10, p11, p1m1))
    (i_a, s_a, p11_a, p1m1_a), (i_b, s_b, p11_b, p1m1_b) = legs[0], legs[-1]
    g11 = p11_a * i_b + i_a * p11_b - 2 * s_a * s_b
    g1m1 = p1m1_a * i_b + i_a * p1m1_b + 2 * s_a * s_b
    big_l = np.arange(Lmax + 1, dtype=float)
    return big_l * (big_l + 1) / 2 * q.spin1_project(g11, g1m1, theta, w, Lmax, nth)


def lensing_normalisation(cl_grad, cl_tot_a, cl_tot_b, lmin, lmax, Lmax) -> np.ndarray:
    """Hu–Okamoto N^φ_L of the TT lensing-potential estimator (L = 0 … Lmax; N_0 = 0):
    1/N = Σ (2ℓ₁+1)(2ℓ₂+1)/(4π) (3j)² f²/(2 C^A C^B) with f of :func:`lensing_kernels`,
    in the spin-1 form of :func:`lensing_f2_sum` (the Casimir-form kernels lose all
    precision at L ≲ 5 for ℓ ~ 4000: ``docs/sphere.md``)."""
    _, _, ia, ib = _legs(cl_tot_a, cl_tot_b, lmin, lmax)
    return _inverse(0.5 * lensing_f2_sum(cl_grad, ia, ib, Lmax), zero_monopole=True)


def lensing_n0(cl_grad, cl_tot, lmin, lmax, Lmax, spectra) -> np.ndarray:
    """Gaussian N0 of ⟨φ̂^{AB} φ̂^{CD*}⟩ (L = 0 … Lmax) in the spin-1 form: with f symmetric,

        N0 = N^{AB} N^{CD} Σ (...)(3j)² f² [C^{AC}_ℓ₁ C^{BD}_ℓ₂/(C^A C^C)_ℓ₁ (C^B C^D)_ℓ₂
                                          + C^{AD}_ℓ₁ C^{BC}_ℓ₂/(C^A C^D)_ℓ₁ (C^B C^C)_ℓ₂]/4.

    ``cl_tot`` = the four filters' C^tot (A, B, C, D); ``spectra`` a dict of the true
    ``ac``, ``bd``, ``ad``, ``bc`` cross-spectra (μK²).
    """
    lo, hi = _ell_range(lmin, lmax)
    inv = [_inv_tot(t, f"cl_tot[{i}]", lo, hi) for i, t in enumerate(cl_tot)]
    s = {k: _spectrum(spectra[k], f"spectra[{k!r}]", hi) for k in ("ac", "bd", "ad", "bc")}
    ia, ib, ic, id_ = inv
    direct = lensing_f2_sum(cl_grad, s["ac"] * ia * ic, s["bd"] * ib * id_, Lmax)
    cross = lensing_f2_sum(cl_grad, s["ad"] * ia * id_, s["bc"] * ib * ic, Lmax)
    nab = _inverse(0.5 * lensing_f2_sum(cl_grad, ia, ib, Lmax), zero_monopole=True)
    ncd = _inverse(0.5 * lensing_f2_sum(cl_grad, ic, id_, Lmax), zero_monopole=True)
    return nab * ncd * (direct + cross) / 4


def k_n0(cl_pksz, cl_tot, lmin, lmax, Lmax, spectra=None) -> np.ndarray:
    """Gaussian N0 of ⟨K^{AB} K^{CD*}⟩ (``unit`` convention), L = 0 … Lmax.

    ``cl_tot``: the filters' C^tot, one array (all four legs alike) or a sequence
    (A, B, C, D). ``spectra``: the legs' true cross-spectra, a dict with keys ``ac``, ``bd``,
    ``ad``, ``bc`` (default: for identical legs the filter's C^tot, where N0 = 2 N; legs
    that differ need the dict).
    """
    tots = [cl_tot] * 4 if np.ndim(cl_tot) == 1 else list(cl_tot)
    if len(tots) != 4:
        raise ValueError(f"cl_tot must be one spectrum or four (A, B, C, D), got {len(tots)}")
    same = all(t is tots[0] for t in tots)
    if spectra is None:
        if not same:
            raise ValueError("spectra (dict with ac, bd, ad, bc) must be given when the legs differ")
        spectra = dict.fromkeys(("ac", "bd", "ad", "bc"), tots[0])
    missing = {"ac", "bd", "ad", "bc"} - set(spectra)
    if missing:
        raise ValueError(f"spectra lacks {sorted(missing)}")
    hi = int(np.floor(lmax))
    gab, fab = k_kernels(cl_pksz, tots[0], None if tots[1] is tots[0] else tots[1], lmin, lmax)
    gcd, fcd = k_kernels(cl_pksz, tots[2], None if tots[3] is tots[2] else tots[3], lmin, lmax)
    nab = quadratic_normalisation(gab, fab, Lmax, hi)
    ncd = nab if (tots[2] is tots[0] and tots[3] is tots[1]) else quadratic_normalisation(gcd, fcd, Lmax, hi)
    return gaussian_n0(gab, gcd, Lmax, hi, norm_ab=nab, norm_cd=ncd, **{f"cl_{k}": spectra[k] for k in
                                                                        ("ac", "bd", "ad", "bc")})
