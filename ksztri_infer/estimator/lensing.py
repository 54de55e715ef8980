"""Lensing (Hu–Okamoto TT) and point-source quadratic estimators.

See ``docs/estimator.md``, "Lensing and source hardening".

Mode couplings, with l₁ = l, l₂ = L − l and C the lensed-gradient (or unlensed) TT
spectrum without noise:

    f^φ(l₁, l₂) = C_{l₁} (L·l₁) + C_{l₂} (L·l₂)
    f^s(l₁, l₂) = 1

Weights are the optimal ones, g = f / (2 C^A_{l₁} C^B_{l₂}) on [lmin, lmax], so for identical
legs N = 1/R^{xx} with R^{xy} = ∫ f^x f^y / (2 C C) (the Hu–Okamoto normalisation for φ).
The lensing estimate costs 3 inverse + 2 forward transforms for identical legs.

On a backend whose ``kernel_form`` is ``"casimir"`` (the sphere) the coupling is written
with symbolic dot products, f^φ = (L·l₁) C_{l₁} + (L·l₂) C_{l₂} (``Term.dot``): the
backend integrates them (the sphere: spin-1 Wigner functions, free of cancellation), and
the leg maps use their Casimir expansion L·l₁ = (L² + l₁² − l₂²)/2 (exact on the plane; on
the sphere, with ℓ² → ℓ(ℓ+1), the full-sky Hu–Okamoto coupling times the Gaunt factor):
``docs/harmonic_backend.md``, "Kernel forms".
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

    @property
    def form(self) -> str:
        """The kernel form used: the working grid's ``kernel_form``."""
        return self.work.kernel_form

    @cached_property
    def coupling_kernel(self):
        cg = self._cg
        if self.form == "casimir":
            return (kn.Term(cg, kn.ONE, dot=(1, 0)), kn.Term(kn.ONE, cg, dot=(0, 1)))
        terms = []
        for mono in _UNIT:
            cgl = kn.Factor(cg.name, cg.values, mono)
            terms.append(kn.Term(cgl, kn.ONE, mono))
            terms.append(kn.Term(kn.ONE, cgl, mono))
        return tuple(terms)

    @cached_property
    def norm_work(self):
        """N^φ_L; 0 at L = 0, where φ has no response (the Casimir form's integral there is
        a cancellation to round-off, not a zero)."""
        norm = super().norm_work
        norm[self.work.lmap == 0] = 0.0
        return norm

    @cached_property
    def weight_kernel(self):
        ia, ib = self.legs.inv_tot("a"), self.legs.inv_tot("b")
        return kn.scaled(tuple(kn.Term(t.left, t.right, t.lmono, 0.5 * t.weight, t.lcasimir, t.dot)
                               for t in self.coupling_kernel), ia, ib)

    @cached_property
    def recon_kernel(self):
        """The weight kernel with its dot products in Casimirs (the Casimir form's maps)."""
        if self.form != "casimir":
            return self.weight_kernel
        return kn.expand_dots(self.weight_kernel, kn.Factor("casimir", self.work.casimir))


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
