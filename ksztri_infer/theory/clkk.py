"""C_L^KK: Limber and flat-sky non-Limber evaluation (Smith & Ferraro 2017, eq. 9).

Equations and conventions: ``docs/theory.md``, "C_L^KK in the Limber approximation",
"Non-Limber C_L^KK" and "Normalisation conventions".

    C_L^KK = ∫ dz H(z)/(c χ(z)²) (dK/dz)² P_η^⊥(L/χ(z))                      (Limber)
    dK/dz  = N_0 ∫ d²l/(2π)² W_l² dC_l^{kSZ}/dz = N_0 ∫ l dl/(2π) W_l² dC_l/dz,

in the package's normalisation (``unit``): the measured K has (N_L)^{-1} = ∫ d²l/(2π)² u_l
u_{L−l} W_l W_{L−l} with W = u/C^tot on [l_min, l_max], whose L → 0 value is N_0^{-1} =
∫ l dl/(2π) u_l² W_l². With dC_l/dz = u_l² p(z), dK/dz = p(z) exactly.

Non-Limber (flat sky). With W(χ) = dK/dz dz/dχ and the anisotropic P_η(k_⊥, k_∥),

    C_L = ∫∫ dχ₁ dχ₂ W₁W₂/(χ₁χ₂) ∫_0^∞ dk_∥/π cos(k_∥(χ₁ − χ₂)) P_η(L/√(χ₁χ₂), k_∥),

which tends to the Limber form when P_η varies slowly in k_∥ over the kernel's inverse
width. :func:`clkk` evaluates it as C_L^Limber · R_L with
R_L = ∫ dk_∥ |W̃(k_∥)|² P_η(L/χ̄, k_∥) / [P_η(L/χ̄, 0) ∫ dk_∥ |W̃|²], W̃ = ∫ dχ W/χ e^{ik_∥χ}
and χ̄ the Limber-weighted mean distance (the χ spread within the kernel is kept by the
Limber factor; the error of the split is second order and tested against the double
integral, :func:`clkk_flat_sky_direct`, to < 1 %).

Other normalisations (``ksztri_infer.conventions``) are per-L factors on C^KK,
(N^{-1}/D)²: ``filter`` D = ∫ d²l/(2π)² W_l W_{L−l} ≈ ∫ l dl/2π W_l², ``r24_act``
D = F̄ = ∫ W_l² B_l² F_l d ln l, ``r24_spt`` D = F̄ = ∫ l dl/2π W_l² B_l² F_l (B_l the effective
beam, F_l an ℓ weighting, both 1 unless given; for B = F = 1, ``r24_spt`` is the L → 0
``filter``).

Optional finite-L response (``exact_response=True``): the estimator's response to a
modulation η_L of a power spectrum S_l is N_L ∫ d²l/(2π)² W_l W_{L−l} ½(S_l + S_{L−l}),
which tends to N_0 ∫ l dl/2π W_l² S_l as L → 0. The ratio (exact for separable
dC_l/dz = S_l p(z), applied with the model's total C_l otherwise) multiplies dK/dz. The
2D integrals are done in polar coordinates (Gauss–Legendre in angle, ℓ-sum in l).

Units: ℓ, L dimensionless; C_l in μK² (u_l in μK); K dimensionless; C_L^KK dimensionless;
χ in Mpc, k in 1/Mpc.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import check_convention
from ..flatsky.spectra import check_spectrum
from .cosmology import C_KM_S, Cosmology, default_cosmology
from .peta import _gl, default_p_eta

__all__ = ["KFilter", "clkk", "clkk_limber", "clkk_binned", "clkk_flat_sky_direct",
           "nonlimber_ratio", "dk_dz"]


def _trapz_weights(n: int) -> np.ndarray:
    w = np.ones(n)
    w[0] = w[-1] = 0.5
    return w


class KFilter:
    """The K estimator's 1D filter: W_l = u_l / C^tot_l on [lmin, lmax] (ℓ-indexed arrays).

    Parameters
    ----------
    u : ℓ-indexed sqrt(C_l^pkSZ) [μK] (the assumed kSZ spectrum's square root).
    cl_tot : ℓ-indexed total (beam-deconvolved) power [μK²].
    lmin, lmax : multipole range of the filter (inclusive).
    n0_inv : optional override of N_0^{-1} (a float, or a callable ``f(filter) -> float``),
        e.g. the estimator's 2D-grid normalisation at L → 0.
    beam, f_weight : optional ℓ-indexed B_l and F_l for the ``r24_*`` conventions.
    """

    def __init__(self, u, cl_tot, lmin: int, lmax: int, n0_inv=None, beam=None,
                 f_weight=None):
        lmin, lmax = int(lmin), int(lmax)
        if not 1 <= lmin < lmax:
            raise ValueError(f"need 1 ≤ lmin < lmax, got lmin={lmin}, lmax={lmax}")
        self.lmin, self.lmax = lmin, lmax
        self.u = check_spectrum(u, "u", lmax=lmax)
        if np.any(self.u[lmin : lmax + 1] < 0):
            raise ValueError("u must be ≥ 0 on [lmin, lmax]")
        self.cl_tot = check_spectrum(cl_tot, "cl_tot", lmax=lmax, positive_range=(lmin, lmax))
        self.ell = np.arange(lmin, lmax + 1, dtype=float)
        self.W = self.u[lmin : lmax + 1] / self.cl_tot[lmin : lmax + 1]
        # ∫ l dl/2π (...) as the trapezoid sum over integer ℓ
        self._wl = _trapz_weights(self.ell.size) * self.ell / (2 * np.pi)
        n0i = float(np.sum(self._wl * self.u[lmin : lmax + 1] ** 2 * self.W**2))
        if n0_inv is not None:
            n0i = float(n0_inv(self) if callable(n0_inv) else n0_inv)
            if not (np.isfinite(n0i) and n0i > 0):
                raise ValueError(f"n0_inv must be a positive number, got {n0i!r}")
        self.n0_inv = n0i
        self.beam = None if beam is None else check_spectrum(beam, "beam", lmax=lmax)
        self.f_weight = (None if f_weight is None
                         else check_spectrum(f_weight, "f_weight", lmax=lmax))

    # ---- 1D integrals -----------------------------------------------------------------
    def n0_inv_1d(self) -> float:
        """∫ l dl/(2π) u_l² W_l² (the squeezed-limit N_0^{-1}, 1D)."""
        return float(np.sum(self._wl * self.u[self.lmin : self.lmax + 1] ** 2 * self.W**2))

    def w2_integral(self, spectra) -> np.ndarray:
        """∫ l dl/(2π) W_l² S_l for S of shape (..., n_ell) on ``self.ell``."""
        return np.asarray(spectra) @ (self._wl * self.W**2)

    def dk_dz(self, dcl_dz) -> np.ndarray:
        """dK/dz = N_0 ∫ l dl/2π W² dC_l/dz for dC/dz of shape (n_z, n_ell) on ``self.ell``."""
        return self.w2_integral(dcl_dz) / self.n0_inv

    # ---- 2D (finite-L) integrals ------------------------------------------------------
    def conv(self, a, b, L, n_phi: int = 96) -> np.ndarray:
        """∫ d²l/(2π)² a_l b_{|L−l|} for ℓ-indexed a, b (zero outside [lmin, lmax]).

        Polar coordinates about the origin: l on integer ℓ ∈ [lmin, lmax] (trapezoid),
        angle by Gauss–Legendre on [0, π] (×2 by symmetry); b interpolated linearly.
        """
        L = np.atleast_1d(np.asarray(L, dtype=float))
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        x, w = _gl(n_phi)
        phi = 0.5 * np.pi * (x + 1)
        wphi = 0.5 * np.pi * w
        ell = self.ell
        aw = a[self.lmin : self.lmax + 1] * self._wl * 2 * np.pi  # l dl (trapezoid)
        ell_full = np.arange(b.size, dtype=float)
        bb = np.where((ell_full >= self.lmin) & (ell_full <= self.lmax), b, 0.0)
        out = np.empty(L.size)
        for i, Li in enumerate(L):
            m = np.sqrt(np.maximum(ell[:, None] ** 2 + Li**2 - 2 * ell[:, None] * Li *
                                   np.cos(phi)[None, :], 0.0))
            bm = np.interp(m, ell_full, bb, right=0.0)
            out[i] = 2.0 * np.sum(aw[:, None] * bm * wphi[None, :]) / (2 * np.pi) ** 2
        return out

    def _full(self, arr):
        out = np.zeros(self.lmax + 1)
        out[self.lmin :] = arr
        return out

    def n_inv(self, L, **kw) -> np.ndarray:
        """(N_L)^{-1} = ∫ d²l/(2π)² u_l u_{L−l} W_l W_{L−l} (finite L)."""
        uw = self._full(self.u[self.lmin : self.lmax + 1] * self.W)
        return self.conv(uw, uw, L, **kw)

    def response_ratio(self, S, L, **kw) -> np.ndarray:
        """[N_L ∫ W_l W_{L−l} ½(S_l + S_{L−l})] / [N_0 ∫ l dl/2π W² S] for ℓ-indexed S."""
        S = np.asarray(S, dtype=float)
        W = self._full(self.W)
        sw = self._full(self.W * S[self.lmin : self.lmax + 1])
        num = self.conv(sw, W, L, **kw) / self.n_inv(L, **kw)  # symmetric: ½(a+b) → a
        den = float(np.sum(self._wl * self.W**2 * S[self.lmin : self.lmax + 1])) / self.n0_inv
        return num / den

    # ---- conventions ------------------------------------------------------------------
    def convention_factor(self, convention: str, L=None, exact: bool = False) -> np.ndarray:
        """Multiplicative factor converting this package's (``unit``) C^KK to ``convention``.

        ``unit``: 1. ``filter``: (N^{-1}/D)² with D = ∫ l dl/2π W² (or the finite-L
        ∫ W_l W_{L−l} and N_L^{-1} if ``exact``). ``r24_act``: (N^{-1}/F̄)²,
        F̄ = ∫ W² B² F d ln l; ``r24_spt``: F̄ = ∫ l dl/2π W² B² F (N^{-1} = N_L^{-1} if
        ``exact``). The same factors as ``KEstimator.convention_factor`` squared. Names of
        old files ('ksztri', 'r24') are read as 'unit', 'r24_act'. Returns an array over
        ``L`` (a one-element array if L is None).
        """
        convention = check_convention(convention, legacy=True)
        L = np.atleast_1d(np.asarray(0.0 if L is None else L, dtype=float))
        if convention == "unit":
            return np.ones(L.size)
        ninv = self.n_inv(L) if exact else np.full(L.size, self.n0_inv)
        if convention == "filter":
            if exact:
                W = self._full(self.W)
                d = self.conv(W, W, L)
            else:
                d = np.full(L.size, float(np.sum(self._wl * self.W**2)))
        else:
            sl = slice(self.lmin, self.lmax + 1)
            b2 = 1.0 if self.beam is None else self.beam[sl] ** 2
            fl = 1.0 if self.f_weight is None else self.f_weight[sl]
            # d ln l = dl / l (ACT appendix); l dl / 2π = d²l/(2π)² (SPT's get_kbar_filter)
            measure = 1.0 / self.ell if convention == "r24_act" else self.ell / (2 * np.pi)
            integrand = self.W**2 * b2 * fl * measure
            d = np.full(L.size, float(np.sum(_trapz_weights(self.ell.size) * integrand)))
        return (ninv / d) ** 2


@dataclass
class _ZGrid:
    z: np.ndarray
    w: np.ndarray


def _zgrid(lo, hi, n):
    x, w = _gl(n)
    return _ZGrid(0.5 * (hi - lo) * x + 0.5 * (hi + lo), 0.5 * (hi - lo) * w)


def dk_dz(model, filt: KFilter, z) -> np.ndarray:
    """dK/dz at redshifts z for a kSZ model (dimensionless per unit z)."""
    z = np.atleast_1d(np.asarray(z, dtype=float))
    if hasattr(model, "kernel") and hasattr(model, "shape"):
        return model.kernel(z) * float(filt.w2_integral(model.shape(filt.ell))) / filt.n0_inv
    return filt.dk_dz(model.dcl_dz(filt.ell, z))


def _check_L(L):
    L = np.atleast_1d(np.asarray(L, dtype=float))
    if L.ndim != 1 or np.any(~np.isfinite(L)) or np.any(L <= 0):
        raise ValueError("L must be a 1D array of positive multipoles")
    return L


def _radial(model, filt, cosmo, n_z):
    lo, hi = model.z_support()
    g = _zgrid(lo, hi, int(n_z))
    dk = dk_dz(model, filt, g.z)
    return g, dk, cosmo.chi(g.z)


def _uniform_radial(model, filt, cosmo, g, dk, chi, per_sigma: int = 10, n_max: int = 8192):
    """The kernel on a uniform z grid fine enough for W̃ (≥ ``per_sigma`` nodes per σ_χ)."""
    b = g.w * cosmo.H(g.z) / C_KM_S * dk**2 / chi**2
    if not np.any(b > 0):
        return g.z, g.w, dk, chi
    chibar = float(np.sum(b * chi) / np.sum(b))
    sig = float(np.sqrt(np.sum(b * (chi - chibar) ** 2) / np.sum(b)))
    lo, hi = model.z_support()
    span = float(cosmo.chi(hi) - cosmo.chi(lo))
    n = int(min(max(per_sigma * span / max(sig, 1e-3 * chibar), 64), n_max))
    h = (hi - lo) / n
    z = lo + h * (np.arange(n) + 0.5)  # midpoint rule: never at z = 0
    return z, np.full(n, h), dk_dz(model, filt, z), cosmo.chi(z)


def nonlimber_ratio(L, z, w, dk, chi, cosmo: Cosmology, p_eta, n_k: int = 256,
                    u_max: float = 10.0) -> np.ndarray:
    """R_L = C_L^non-Limber / C_L^Limber for the radial kernel dK/dz on z nodes (module doc).

    ``z, w``: quadrature nodes and weights of the z integral; ``dk``: dK/dz there; ``chi``:
    χ(z) [Mpc]. ``p_eta`` needs ``aniso(k_perp, k_par)`` (:class:`~.peta.PEtaTable`).
    k_∥ runs over Gauss–Legendre nodes in ln k_∥ up to ``u_max``/σ_χ (σ_χ the kernel's
    Limber-weighted rms width), plus the analytic [0, k_lo] piece.
    """
    L = _check_L(L)
    b = w * cosmo.H(z) / C_KM_S * dk**2 / chi**2  # Limber weights
    if not np.any(b > 0):
        return np.ones(L.size)
    chibar = float(np.sum(b * chi) / np.sum(b))
    sig = float(np.sqrt(np.sum(b * (chi - chibar) ** 2) / np.sum(b)))
    sig = max(sig, 1e-3 * chibar)
    a = w * dk / chi  # W dχ / χ
    kperp = L / chibar
    # W̃ is a sum over the nodes: keep k_∥ Δχ < π/2 so the sum cannot alias
    k_hi = min(u_max / sig, 0.5 * np.pi / max(float(np.max(np.diff(np.sort(chi)))), 1e-12))
    k_lo = 1e-3 * min(float(np.min(kperp)), 1.0 / sig)
    x, wx = _gl(int(n_k))
    lk = 0.5 * np.log(k_hi / k_lo) * x + 0.5 * np.log(k_hi * k_lo)
    kpar = np.exp(lk)
    wk = 0.5 * np.log(k_hi / k_lo) * wx * kpar  # dk_∥
    ph = kpar[:, None] * (chi - chibar)[None, :]
    wt2 = (np.cos(ph) @ a) ** 2 + (np.sin(ph) @ a) ** 2  # |W̃(k_∥)|²
    w0 = float(np.sum(a)) ** 2  # |W̃(0)|², for the [0, k_lo] piece
    p0 = p_eta.aniso(kperp, 0.0)
    num = p_eta.aniso(kperp[:, None], kpar[None, :]) @ (wk * wt2) + p0 * w0 * k_lo
    den = p0 * (float(np.sum(wk * wt2)) + w0 * k_lo)
    return num / den


def clkk(L, model, filt: KFilter, cosmo: Cosmology | None = None, p_eta=None,
         n_z: int = 160, exact_response: bool = False, limber: bool = True) -> np.ndarray:
    """C_L^KK (dimensionless) at multipoles L for one kSZ ``model`` (module doc).

    ``model``: a pkSZ/late-kSZ model (``dcl_dz``, ``z_support``). ``p_eta``: the P_η table
    (default: Planck18 linear; a plain callable k → P_η^⊥ is enough for ``limber=True``).
    ``n_z``: Gauss–Legendre nodes of the z integral on the model's support. ``limber``:
    False multiplies by the flat-sky non-Limber ratio :func:`nonlimber_ratio`.
    """
    L = _check_L(L)
    cosmo = default_cosmology() if cosmo is None else cosmo
    p_eta = default_p_eta() if p_eta is None else p_eta
    g, dk, chi = _radial(model, filt, cosmo, n_z)
    wz = g.w * cosmo.H(g.z) / C_KM_S / chi**2 * dk**2
    k = L[:, None] / chi[None, :]
    out = p_eta(k) @ wz
    if not limber:
        zu, wu, dku, chiu = _uniform_radial(model, filt, cosmo, g, dk, chi)
        out = out * nonlimber_ratio(L, zu, wu, dku, chiu, cosmo, p_eta)
    if exact_response:
        S = np.zeros(filt.lmax + 1)
        S[filt.lmin :] = model.cl(filt.ell)
        out = out * filt.response_ratio(S, L) ** 2
    return out


def clkk_limber(L, model, filt: KFilter, cosmo: Cosmology | None = None, p_eta=None,
                n_z: int = 160, exact_response: bool = False) -> np.ndarray:
    """The Limber C_L^KK, :func:`clkk` with ``limber=True``."""
    return clkk(L, model, filt, cosmo=cosmo, p_eta=p_eta, n_z=n_z,
                exact_response=exact_response, limber=True)


def clkk_flat_sky_direct(L, model, filt: KFilter, cosmo: Cosmology | None = None, p_eta=None,
                         n_z: int = 96, n_k: int = 4000, u_max: float = 10.0) -> np.ndarray:
    """Reference (slow) flat-sky non-Limber C_L^KK: the double χ integral of the module doc.

    Every pair of z nodes with P_η(L/√(χ₁χ₂), k_∥) and a uniform k_∥ grid up to
    ``u_max``/σ_χ (trapezoid). For tests of :func:`clkk`.
    """
    L = _check_L(L)
    cosmo = default_cosmology() if cosmo is None else cosmo
    p_eta = default_p_eta() if p_eta is None else p_eta
    g, dk, chi = _radial(model, filt, cosmo, n_z)
    b = g.w * cosmo.H(g.z) / C_KM_S * dk**2 / chi**2
    chibar = float(np.sum(b * chi) / np.sum(b))
    sig = float(np.sqrt(np.sum(b * (chi - chibar) ** 2) / np.sum(b)))
    a = g.w * dk  # W dχ
    kpar = np.linspace(0.0, u_max / sig, int(n_k))
    wk = np.full(kpar.size, kpar[1] - kpar[0])
    wk[0] = wk[-1] = 0.5 * wk[0]
    d = chi[:, None] - chi[None, :]
    chi12 = np.sqrt(chi[:, None] * chi[None, :])
    aa = (a[:, None] * a[None, :]) / (chi[:, None] * chi[None, :])
    iu = np.triu_indices(chi.size)
    mult = np.where(iu[0] == iu[1], 1.0, 2.0)
    dd, cc, ww = d[iu], chi12[iu], aa[iu] * mult
    out = np.empty(L.size)
    for i, Li in enumerate(L):
        acc = 0.0
        for s in range(0, dd.size, 512):
            sl = slice(s, s + 512)
            pe = p_eta.aniso((Li / cc[sl])[:, None], kpar[None, :])
            acc += float(np.sum(ww[sl] * ((np.cos(dd[sl][:, None] * kpar[None, :]) * pe) @ wk)))
        out[i] = acc / np.pi
    return out


def clkk_binned(L_edges, model, filt: KFilter, n_sub: int = 8, **kw) -> np.ndarray:
    """Mode-weighted bin averages ∫ L dL C_L / ∫ L dL over each [L_i, L_{i+1}) (GL sub-samples).

    Keywords go to :func:`clkk` (e.g. ``limber=False``)."""
    e = np.asarray(L_edges, dtype=float)
    if e.ndim != 1 or e.size < 2 or np.any(np.diff(e) <= 0) or e[0] <= 0:
        raise ValueError("L_edges must be a strictly increasing 1D array of positive values")
    x, w = _gl(n_sub)
    lo, hi = e[:-1, None], e[1:, None]
    Ls = 0.5 * (hi - lo) * x[None, :] + 0.5 * (hi + lo)
    ws = 0.5 * (hi - lo) * w[None, :] * Ls
    c = clkk(Ls.ravel(), model, filt, **kw).reshape(Ls.shape)
    return np.sum(ws * c, axis=1) / np.sum(ws, axis=1)
