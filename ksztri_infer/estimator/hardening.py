"""Bias-hardened estimators (Namikawa et al. 2013, Osborne et al. 2014).

See ``docs/estimator.md``, "Lensing and source hardening".

For unit-response estimators x̂_i (the primary first, then the contaminants), the
response matrix is M_ij(L) = N^i ∫ g^i f^j, ⟨x̂_i⟩ = Σ_j M_ij x_j. The hardened estimate
is the first component of M^{-1} x̂: unit response to the primary field and zero response
to every contaminant. For one contaminant this is

    x^{BH} = (x̂ − N^x R^{xy} ŷ) / (1 − N^x N^y (R^{xy})²)

when both estimators are optimal for identical legs (then M_ij = N^i R^{ij}). Its
Gaussian noise is (M^{-1} C M^{-T})_{00}, with C the Gaussian covariance of the x̂_i; for
optimal estimators C = diag(N) R diag(N) and this reduces to (R^{-1})_{00}, i.e.
N^x / (1 − N^x N^y R^{xy}²) for one contaminant.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from . import kernels as kn
from .base import _fill_leg_maps
from .k import KEstimator
from .lensing import LensingEstimator, SourceEstimator

__all__ = ["HardenedEstimator", "harden_k"]


class HardenedEstimator:
    """Harden ``primary`` against ``contaminants`` (estimators on the same legs and grid)."""

    def __init__(self, primary, contaminants):
        contaminants = list(contaminants)
        if not contaminants:
            raise ValueError("contaminants must name at least one estimator to harden against")
        for c in contaminants:
            primary._check_compatible(c)
            if c.legs.tok_a != primary.legs.tok_a or c.legs.tok_b != primary.legs.tok_b:
                raise ValueError(
                    "hardening needs all estimators built on the same legs (C^tot, l range, mask)"
                )
        self.primary = primary
        self.contaminants = contaminants
        self.estimators = [primary, *contaminants]
        self.kind = primary.kind + "-BH(" + ",".join(c.kind for c in contaminants) + ")"

    @property
    def geometry(self):
        return self.primary.geometry

    @property
    def work(self):
        return self.primary.work

    @property
    def legs(self):
        return self.primary.legs

    @cached_property
    def response_matrix(self) -> np.ndarray:
        """M_ij on the working grid, shape (n, n, *work.hshape)."""
        ests = self.estimators
        n = len(ests)
        m = np.zeros((n, n) + self.work.hshape)
        for i, ei in enumerate(ests):
            for j, ej in enumerate(ests):
                m[i, j] = 1.0 if i == j else ei.response_work(ej.coupling_kernel)
        return m

    @cached_property
    def _coeffs(self) -> np.ndarray:
        """First row of M^{-1}: hardened = Σ_j c_j x̂_j; shape (n, *work.hshape)."""
        m = np.moveaxis(self.response_matrix, (0, 1), (-2, -1))
        ok = self._all_defined
        inv = np.zeros_like(m)
        inv[ok] = np.linalg.inv(m[ok])
        coeffs = np.moveaxis(inv[..., 0, :], -1, 0)
        # where a contaminant estimator is undefined (L = 0 for lensing, whose response
        # vanishes there) the primary is left as it is
        alone = self.legs.out_mask & (self.primary.norm_work != 0) & ~ok
        coeffs[0][alone] = 1.0
        return coeffs

    @cached_property
    def _all_defined(self) -> np.ndarray:
        ok = self.legs.out_mask.copy()
        for est in self.estimators:
            ok &= est.norm_work != 0
        return ok

    def reconstruct_work(self, ta, tb=None) -> np.ndarray:
        """Hardened estimate on the working grid; leg maps are shared between estimators."""
        same = (tb is None or tb is ta) and self.legs.same
        maps_a = self.filter_leg(ta, "a", "ta")
        maps_b = self.filter_leg(ta if tb is None else tb, "b", "tb", cache=maps_a if same else None)
        return self.combine(maps_a, maps_b)

    def reconstruct(self, ta, tb=None) -> np.ndarray:
        """Hardened estimate on the input grid (harmonic in, harmonic out)."""
        return self.legs.to_input(self.reconstruct_work(ta, tb))

    def filter_leg(self, t_harm, leg="a", name="map", cache=None) -> dict:
        """All estimators' filtered maps of one leg, sharing factors (one transfer of the field)."""
        factors = [f for est in self.estimators for f in est.leg_factors(leg)]
        return _fill_leg_maps(self.primary, factors, t_harm, name, cache)

    def combine(self, maps_a, maps_b, modes=None) -> np.ndarray:
        """Σ_j c_j x̂_j from filtered leg maps (``modes``: compact output, as for the primary)."""
        if modes is None:
            out = np.zeros(self.work.hshape, dtype=complex)
            for c, est in zip(self._coeffs, self.estimators):
                out += c * est.combine(maps_a, maps_b)
            return out
        out = np.zeros(modes.size, dtype=complex)
        for c, est in zip(self._coeffs, self.estimators):
            out += modes.take(c) * est.combine(maps_a, maps_b, modes)
        return out

    @property
    def norm_work(self) -> np.ndarray:
        """The primary's normalisation (the hardened estimate keeps unit response)."""
        return self.primary.norm_work

    def fingerprint(self) -> str:
        """Hash of the primary's and every contaminant's fingerprint (order matters)."""
        import hashlib

        blob = "BH|" + "|".join(e.fingerprint() for e in self.estimators)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def _terms(self):
        """(coefficient map, estimator) pairs whose sum is the hardened estimate."""
        return list(zip(self._coeffs, self.estimators))

    def n0_work(self, other=None, *, cl_ac=None, cl_bd=None, cl_ad=None, cl_bc=None) -> np.ndarray:
        """Gaussian N0 of ⟨x̂^{BH} ŷ^*⟩, Σ_ij c^x_i c^y_j N0(x̂_i, ŷ_j) on the working grid.

        ``other`` is the CD estimator, hardened or plain (default: this one, giving
        N^{BH} = (M^{-1} C M^{-T})_{00}); spectra as :meth:`QuadraticEstimator.n0_work`.
        """
        spectra = dict(cl_ac=cl_ac, cl_bd=cl_bd, cl_ad=cl_ad, cl_bc=cl_bc)
        if other is not None and not hasattr(other, "n0_work"):
            raise TypeError(f"other must be an estimator "
                            f"(spectra are keyword-only), got {type(other).__name__}")
        if other is None or other is self:
            ests, c = self.estimators, self._coeffs
            total = np.zeros(self.work.hshape)
            for i, ei in enumerate(ests):
                for j, ej in enumerate(ests):
                    if j < i:
                        continue
                    cov = ei.n0_work(ej, **spectra)
                    total += (1 if i == j else 2) * (c[i] * c[j] * cov)
            return total
        other_terms = other._terms() if isinstance(other, HardenedEstimator) else [(1.0, other)]
        total = np.zeros(self.work.hshape)
        for ci, ei in self._terms():
            for cj, ej in other_terms:
                total += ci * cj * ei.n0_work(ej, **spectra)
        return total

    def n0(self, other=None, *, cl_ac=None, cl_bd=None, cl_ad=None, cl_bc=None) -> np.ndarray:
        """Gaussian N0 on the input grid (see :meth:`n0_work`; N^{BH} by default)."""
        return self.legs.to_input(
            self.n0_work(other, cl_ac=cl_ac, cl_bd=cl_bd, cl_ad=cl_ad, cl_bc=cl_bc)).real

    def analytic_noise_optimal(self) -> np.ndarray:
        """(R^{-1})_{00} with R^{ij} = ∫ f^i f^j/(2 C^A C^B): N^{BH} for optimal estimators.

        Independent of the estimators' own weights (K's are W W = 2 f^K/(2CC), so
        N^K = 1/R^{KK} = 2 N_L): equals :meth:`n0` when the legs' C^tot are the true ones.
        """
        ests = self.estimators
        n = len(ests)
        ia, ib = self.legs.inv_tot("a"), self.legs.inv_tot("b")
        r = np.zeros((n, n) + self.work.hshape)
        for i, ei in enumerate(ests):
            for j, ej in enumerate(ests):
                if j < i:
                    r[i, j] = r[j, i]
                    continue
                kern = kn.scaled(kn.product(ei.coupling_kernel, ej.coupling_kernel), ia, ib)
                r[i, j] = 0.5 * kn.integrate(self.work, kern)
        r = np.moveaxis(r, (0, 1), (-2, -1))
        ok = self._all_defined
        out = np.zeros(self.work.hshape)
        out[ok] = np.linalg.inv(r[ok])[:, 0, 0]
        alone = self.legs.out_mask & (self.primary.norm_work != 0) & ~ok
        out[alone] = 1.0 / r[alone][:, 0, 0]
        return self.legs.to_input(out).real


def harden_k(k_est: KEstimator, against=("lensing",), cl_grad=None) -> HardenedEstimator:
    """K hardened against ``'lensing'`` (needs ``cl_grad``), ``'sources'``, or both.

    The contaminant estimators are built on K's legs (same C^tot, l range, Fourier mask,
    Lmax). Note that K's own weights are W^A W^B = 2 · f^K/(2 C C), i.e. optimal.
    """
    lg = k_est.legs
    common = dict(lmin=lg.lmin, lmax=lg.lmax, cl_tot_b=None if lg.same else lg.cl_tot_b,
                  Lmax=lg.Lmax, fourier_mask=lg.fourier_mask_input, crop=lg.crop)
    cont = []
    for name in against:
        if name == "lensing":
            if cl_grad is None:
                raise ValueError("cl_grad is needed to harden against lensing")
            cont.append(LensingEstimator(k_est.geometry, cl_grad, lg.cl_tot_a, **common))
        elif name in ("sources", "source", "src"):
            cont.append(SourceEstimator(k_est.geometry, lg.cl_tot_a, **common))
        else:
            raise ValueError(f"unknown contaminant {name!r}; use 'lensing' and/or 'sources'")
    return HardenedEstimator(k_est, cont)
