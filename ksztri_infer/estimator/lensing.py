"""Lensing (Hu–Okamoto TT) and point-source quadratic estimators.

See ``docs/estimator.md``, "Lensing and source hardening".

Mode couplings, with l₁ = l, l₂ = L − l and C the lensed-gradient (or unlensed) TT
spectrum without noise:

    f^φ(l₁, l₂) = C_{l₁} (L·l₁) + C_{l₂} (L·l₂)
    f^s(l₁, l₂) = 1

Weights are the optimal ones, g = f / (2 C^A_{l₁} C^B_{l₂}) on [lmin, lmax], so for identical
legs N = 1/R^{xx} with R^{xy} = ∫ f^x f^y / (2 C C) (the Hu–Okamoto normalisation for φ).
The lensing estimate costs 3 inverse + 2 forward transforms for identical legs.
"""

from __future__ import annotations

from functools import cached_property

from . import kernels as kn
from .base import QuadraticEstimator

__all__ = ["LensingEstimator", "SourceEstimator"]

_UNIT = ((1, 0), (0, 1))  # monomials l_x, l_y


class LensingEstimator(QuadraticEstimator):
    """Hu–Okamoto TT lensing-potential estimator with unit response to φ.

    ``cl_grad``: the spectrum in the lensing response (μK², ℓ-indexed; the lensed-gradient
    spectrum is the accurate choice). Other parameters as :class:`~.k.KEstimator`.
    ``norm`` is N^φ_L (the Gaussian noise of φ̂ when the legs' C^tot are the true ones).
    """

    kind = "phi"

    def __init__(self, geometry, cl_grad, cl_tot, lmin, lmax, cl_tot_b=None, Lmax=None,
                 fourier_mask=None, crop=True):
        super().__init__(geometry, cl_tot, lmin, lmax, cl_tot_b, Lmax, fourier_mask, crop)
        self._cg = self.legs.spectrum(cl_grad, "Cgrad")

    @cached_property
    def coupling_kernel(self):
        cg = self._cg
        terms = []
        for mono in _UNIT:
            cgl = kn.Factor(cg.name, cg.values, mono)
            terms.append(kn.Term(cgl, kn.ONE, mono))
            terms.append(kn.Term(kn.ONE, cgl, mono))
        return tuple(terms)

    @cached_property
    def weight_kernel(self):
        ia, ib = self.legs.inv_tot("a"), self.legs.inv_tot("b")
        return kn.scaled(tuple(kn.Term(t.left, t.right, t.lmono, 0.5 * t.weight)
                               for t in self.coupling_kernel), ia, ib)


class SourceEstimator(QuadraticEstimator):
    """Point-source (f = 1) estimator with unit response to the Poisson source power field."""

    kind = "src"

    @cached_property
    def coupling_kernel(self):
        return (kn.Term(kn.ONE, kn.ONE),)

    @cached_property
    def weight_kernel(self):
        ia, ib = self.legs.inv_tot("a"), self.legs.inv_tot("b")
        return (kn.Term(ia, ib, (0, 0), 0.5),)
