"""P_η^⊥(k): power spectrum of the squared radial-velocity contrast, k ⊥ line of sight.

η = v_r²/σ² − 1 with v_r the line-of-sight (z) component of a Gaussian linear velocity
field and σ² = ⟨v_r²⟩. By Wick's theorem ⟨η(x) η(y)⟩ = 2 ξ_vr(x − y)²/σ⁴, so

    P_η(k) = 2/σ⁴ ∫ d³q/(2π)³ P_vr(q) P_vr(k − q),   P_vr(q) = μ_q² (f a H/q)² P_m(q),

with μ_q = q_z/q. The factors f a H cancel between numerator and σ⁴ = [(faH)²/(6π²) ∫ P_m dq]²,
so in linear theory P_η depends only on the shape of P_m (``docs/theory.md``, "P_η").

Reduction to 2D (this module's route). For k = k x̂ ⊥ ẑ, write q and p = |k − q| as
the independent variables (bipolar coordinates) and ϕ the azimuth of q about k̂. Then
d³q = (q p/k) dq dp dϕ on the triangle |q − p| ≤ k ≤ q + p, the LOS component is
q_z = q_s sin ϕ with q_s² = q² − ((k² + q² − p²)/2k)² (the same q_z for q and k − q), and
⟨sin⁴ϕ⟩ = 3/8 does the ϕ integral analytically:

    P_η(k) = 2/σ̃⁴ · 3/(32π² k) ∫∫_triangle dq dp  q_s⁴ P(q) P(p) / (q³ p³),
    σ̃² = 1/(6π²) ∫ P(q) dq.

The integrand is symmetric under q ↔ p and regular (q_s ≤ min(q, p)), so we integrate
the half p ≤ q and double it; its inner limits have a kink at p = k/2, where the outer
integral is split. Gauss–Legendre in ln p and ln q.

General direction (non-Limber). For k at an angle μ = k_∥/k to the line of sight, let
q_c = (k² + q² − p²)/2k be the component of q along k̂ and q_s the rest. Then
q_z = q_c μ + q_s ν cos ϕ and (k − q)_z = (k − q_c) μ − q_s ν cos ϕ (ν² = 1 − μ²), and the ϕ
average of q_z² (k − q)_z² is X μ⁴ + Y μ²ν² + Z ν⁴ − V μ²ν², with X = q_c²(k − q_c)²,
Y = ½ q_s²(k − 2q_c)², Z = ⅜ q_s⁴, V = q_c(k − q_c) q_s². So P_η is *exactly* a quadratic
polynomial in μ², P_η(k, μ) = P_0(k) + P_2(k) μ² + P_4(k) μ⁴, with P_0 = P_η^⊥ and the
three coefficients integrals of the same form (:func:`p_eta_coefficients`); the integrand
stays symmetric under q ↔ p.

Units: k [1/Mpc], P_η [Mpc³] (η is dimensionless).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["p_eta_perp", "p_eta_coefficients", "p_eta_plateau", "PEtaTable", "default_p_eta"]


@lru_cache(maxsize=64)
def _gl_cached(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def _gl(n):
    """Gauss–Legendre nodes and weights on [−1, 1] (cached, read-only arrays)."""
    return _gl_cached(int(n))


def _sigma_tilde2(pk, qmin, qmax, n=4000):
    lq = np.linspace(np.log(qmin), np.log(qmax), n)
    q = np.exp(lq)
    return np.trapezoid(pk(q) * q, lq) / (6 * np.pi**2)


def p_eta_coefficients(k, pk, qmin: float = 1e-5, qmax: float = 50.0, n_outer: int = 160,
                       n_inner: int = 96) -> np.ndarray:
    """(P_0, P_2, P_4)(k) [Mpc³] with P_η(k, μ) = P_0 + P_2 μ² + P_4 μ⁴ exactly (module doc).

    μ = k_∥/k is the cosine between k and the line of sight; P_0 = P_η^⊥. Returns an array
    of shape (3, n_k). Arguments as :func:`p_eta_perp`.
    """
    k = np.atleast_1d(np.asarray(k, dtype=float))
    if k.ndim != 1 or np.any(~np.isfinite(k)) or np.any(k <= 0):
        raise ValueError("k must be positive and finite")
    if not (0 < qmin < qmax):
        raise ValueError(f"need 0 < qmin < qmax, got qmin={qmin!r}, qmax={qmax!r}")
    s2 = _sigma_tilde2(pk, qmin, qmax)
    xo, wo = _gl(n_outer)
    xi, wi = _gl(n_inner)
    out = np.zeros((3, k.size))
    for ik, kk in enumerate(k):
        total = np.zeros(3)
        # outer p segments: [qmin, k/2] and [k/2, qmax] (skipping empty ones)
        for lo, hi in ((qmin, min(0.5 * kk, qmax)), (max(0.5 * kk, qmin), qmax)):
            if hi <= lo:
                continue
            a, b = np.log(lo), np.log(hi)
            lp = 0.5 * (b - a) * xo + 0.5 * (b + a)
            p = np.exp(lp)
            wp = 0.5 * (b - a) * wo * p  # dp
            qlo = np.maximum(np.maximum(p, np.abs(kk - p)), qmin)
            qhi = np.minimum(kk + p, qmax)
            ok = qhi > qlo
            if not np.any(ok):
                continue
            p, wp, qlo, qhi = p[ok], wp[ok], qlo[ok], qhi[ok]
            la, lb = np.log(qlo)[:, None], np.log(qhi)[:, None]
            lq = 0.5 * (lb - la) * xi[None, :] + 0.5 * (lb + la)
            q = np.exp(lq)
            wq = 0.5 * (lb - la) * wi[None, :] * q  # dq
            pp = p[:, None]
            qc = (kk**2 + q**2 - pp**2) / (2 * kk)  # component of q along k
            qs2 = np.maximum(q**2 - qc**2, 0.0)
            base = (q * pp / kk) * pk(q) * pk(pp) / (q**4 * pp**4) * wp[:, None] * wq
            X = qc**2 * (kk - qc) ** 2
            Y = 0.5 * qs2 * (kk - 2 * qc) ** 2
            Z = 0.375 * qs2**2
            V = qc * (kk - qc) * qs2
            total += [np.sum(base * Z), np.sum(base * (Y - 2 * Z - V)),
                      np.sum(base * (X - Y + Z + V))]
        # (2π)³ → 2π/(2π)³ (the ϕ average is in X, Y, Z, V), ×2 for the p > q half
        i3 = 2.0 * total * 2 * np.pi / (2 * np.pi) ** 3
        out[:, ik] = 2.0 * i3 / s2**2
    return out


def p_eta_perp(k, pk, qmin: float = 1e-5, qmax: float = 50.0, n_outer: int = 160,
               n_inner: int = 96) -> np.ndarray:
    """P_η^⊥(k) [Mpc³] for the linear matter power ``pk`` (callable of q [1/Mpc] → Mpc³).

    ``qmin``/``qmax`` bound the q and p integrals (P is taken as 0 outside), ``n_outer``
    and ``n_inner`` are the Gauss–Legendre orders of the outer (per segment) and inner
    integrals. Vectorised over k.
    """
    return p_eta_coefficients(k, pk, qmin, qmax, n_outer, n_inner)[0]


def p_eta_plateau(pk, qmin: float = 1e-5, qmax: float = 50.0, n: int = 6000) -> float:
    """Analytic k → 0 limit: P_η(0) = 1/(5π² σ̃⁴) ∫ P(q)²/q² dq  [Mpc³] (⟨μ⁴⟩ = 1/5).

    An independent 1D route for testing :func:`p_eta_perp`.
    """
    lq = np.linspace(np.log(qmin), np.log(qmax), n)
    q = np.exp(lq)
    s2 = _sigma_tilde2(pk, qmin, qmax)
    return float(np.trapezoid(pk(q) ** 2 / q, lq) / (5 * np.pi**2 * s2**2))


class PEtaTable:
    """Tabulated P_η(k_⊥, k_∥) with log-log interpolation in k (constant below k_min, power
    law above) of P_0 = P_η^⊥ and linear interpolation of P_2/P_0, P_4/P_0.

    Calling the table, ``table(k)``, gives P_η^⊥(k) (k ⊥ the line of sight, Limber);
    :meth:`aniso` gives P_η at a general wavevector (non-Limber).
    """

    def __init__(self, pk, kmin: float = 1e-4, kmax: float = 20.0, nk: int = 90, **kw):
        self.k = np.geomspace(kmin, kmax, nk)
        c = p_eta_coefficients(self.k, pk, **kw)
        self.p = c[0]
        self._lk, self._lp = np.log(self.k), np.log(self.p)
        self._r2, self._r4 = c[1] / c[0], c[2] / c[0]
        self._slope_hi = (self._lp[-1] - self._lp[-2]) / (self._lk[-1] - self._lk[-2])

    def _p0(self, lk):
        out = np.interp(lk, self._lk, self._lp)
        out = np.where(lk > self._lk[-1], self._lp[-1] + self._slope_hi * (lk - self._lk[-1]), out)
        return np.exp(out)

    def __call__(self, k):
        """P_η^⊥ [Mpc³] at k [1/Mpc] (array)."""
        k = np.asarray(k, dtype=float)
        return self._p0(np.log(np.maximum(k, 1e-300)))

    def aniso(self, k_perp, k_par):
        """P_η [Mpc³] at k = (k_⊥, k_∥) [1/Mpc] (broadcast arrays): P_0 (1 + r_2 μ² + r_4 μ⁴)."""
        kp = np.asarray(k_perp, dtype=float)
        kl = np.asarray(k_par, dtype=float)
        k2 = kp**2 + kl**2
        k = np.sqrt(np.maximum(k2, 1e-300))
        lk = np.log(k)
        mu2 = np.where(k2 > 0, kl**2 / np.maximum(k2, 1e-300), 0.0)
        r2 = np.interp(lk, self._lk, self._r2)
        r4 = np.interp(lk, self._lk, self._r4)
        return self._p0(lk) * (1.0 + r2 * mu2 + r4 * mu2**2)


@lru_cache(maxsize=4)
def _default_table(z_shape: float) -> PEtaTable:
    from .cosmology import default_cosmology

    cosmo = default_cosmology()
    return PEtaTable(lambda q: cosmo.pk_lin(q, z_shape))


def default_p_eta(z_shape: float = 0.0) -> PEtaTable:
    """P_η^⊥ of the default (Planck18) linear power, cached per process.

    In linear theory P_η is independent of z (only the shape of P_m enters; the massive-ν
    scale-dependent growth changes the shape by < 0.1 % between z = 0 and 10), so one
    table, from P_m(k, z_shape), serves every redshift.
    """
    return _default_table(float(z_shape))
