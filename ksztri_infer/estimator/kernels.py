"""Separable mode-coupling kernels of the quadratic estimators (their algebra).

Every quadratic-estimator quantity (``docs/estimator.md``) is an integral

    I(L) = ∫ d²l/(2π)² k(l, L − l)

of a kernel that is a short sum of separable terms,

    k(l₁, l₂) = Σ_t w_t  L_x^{a_t} L_y^{b_t}  p_t(l₁) q_t(l₂),      L = l₁ + l₂,

where each factor ``p(l) = l_x^m l_y^n P(l)`` is a monomial in the components of l times
a real function even in l (a filter, a spectrum). This module holds the kernel algebra
(:class:`Factor`, :class:`Term`, products, swaps, scalings); evaluating a kernel is the
geometry's job, through the harmonic-backend protocol (``docs/harmonic_backend.md``,
"Estimator integrals"): ``geometry.kernel_integral(kernel)``, ``geometry.leg_maps`` and
``geometry.combine_legs``. On the flat grid each term is one exact FFT convolution
``FT[p(x) q(x)](L)`` (:mod:`ksztri_infer.flatsky.convolution`); the functions
:func:`leg_maps`, :func:`combine`, :func:`apply` and :func:`integrate` below are those
protocol calls under their historical names.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..modes import dot_monomials

__all__ = ["Factor", "Term", "ONE", "product", "swapped", "scaled", "expand_dots", "integrate", "apply",
           "leg_maps", "combine"]


@dataclass(frozen=True, eq=False)
class Factor:
    """A function of one wavevector: ``l_x^mono[0] l_y^mono[1] · values(l)``.

    ``values`` is a real, l → −l symmetric array on the working half plane, or None for
    the constant 1. ``name`` identifies the content (equal names ⇒ equal factors).
    """

    name: str
    values: np.ndarray | None = None
    mono: tuple[int, int] = (0, 0)

    @property
    def degree(self) -> int:
        return self.mono[0] + self.mono[1]

    def __mul__(self, other: Factor) -> Factor:
        if self.values is None and other.values is None:
            values, name = None, "1"
        elif self.values is None:
            values, name = other.values, other.name
        elif other.values is None:
            values, name = self.values, self.name
        else:
            values = self.values * other.values
            name = "*".join(sorted([self.name, other.name]))
        mono = (self.mono[0] + other.mono[0], self.mono[1] + other.mono[1])
        return Factor(name, values, mono)

    @property
    def key(self) -> tuple:
        return (self.name, self.mono)


ONE = Factor("1")


@dataclass(frozen=True, eq=False)
class Term:
    """``weight · L_x^lmono[0] L_y^lmono[1] · (L²)^lcasimir · (L·l₁)^a (L·l₂)^b · left(l₁) right(l₂)``
    with ``dot = (a, b)``.

    ``lcasimir`` is a power of the Casimir L² (flat: |L|²; sphere: L(L+1)); ``dot`` holds
    powers of the rotation-invariant dot products, kept symbolic so that a backend can
    evaluate them without cancellation (the sphere: spin-1 Wigner functions). A backend
    whose ``kernel_form`` is ``"casimir"`` (the sphere) takes isotropic factors, ``lcasimir``
    and ``dot`` only; :func:`expand_dots` writes L·l₁ = (L² + l₁² − l₂²)/2
    (``docs/harmonic_backend.md``, "Kernel forms").
    """

    left: Factor
    right: Factor
    lmono: tuple[int, int] = (0, 0)
    weight: float = 1.0
    lcasimir: int = 0
    dot: tuple[int, int] = (0, 0)


def product(k1, k2) -> tuple[Term, ...]:
    """The kernel ``k1(l₁, l₂) · k2(l₁, l₂)`` (all pairs of terms)."""
    return tuple(
        Term(
            a.left * b.left,
            a.right * b.right,
            (a.lmono[0] + b.lmono[0], a.lmono[1] + b.lmono[1]),
            a.weight * b.weight,
            a.lcasimir + b.lcasimir,
            (a.dot[0] + b.dot[0], a.dot[1] + b.dot[1]),
        )
        for a in k1
        for b in k2
    )


def swapped(kernel) -> tuple[Term, ...]:
    """The kernel with its arguments exchanged, ``k(l₂, l₁)``."""
    return tuple(Term(t.right, t.left, t.lmono, t.weight, t.lcasimir, t.dot[::-1]) for t in kernel)


def scaled(kernel, left: Factor = ONE, right: Factor = ONE) -> tuple[Term, ...]:
    """Multiply every term by ``left(l₁) right(l₂)`` (e.g. spectra in an N0 integral)."""
    return tuple(Term(t.left * left, t.right * right, t.lmono, t.weight, t.lcasimir, t.dot)
                 for t in kernel)


def expand_dots(kernel, lam: Factor) -> tuple[Term, ...]:
    """The kernel with every (L·l₁)^a (L·l₂)^b written in Casimirs, exactly:
    L·l₁ = (L² + λ₁ − λ₂)/2, L·l₂ = (L² + λ₂ − λ₁)/2, with ``lam`` the factor λ(l) = l²
    (flat |l|², sphere ℓ(ℓ+1)). The result has ``dot = (0, 0)`` everywhere."""
    out = []
    for t in kernel:
        for w, c, p, q in dot_monomials(t.dot):
            left, right = t.left, t.right
            for _ in range(p):
                left = left * lam
            for _ in range(q):
                right = right * lam
            out.append(Term(left, right, t.lmono, t.weight * w, t.lcasimir + c))
    return tuple(out)


def leg_maps(geometry, factors, field=None, cache=None) -> dict:
    """Real-space maps of ``factor · field`` for each distinct factor: ``geometry.leg_maps``."""
    return geometry.leg_maps(factors, field, cache)


def combine(geometry, kernel, maps_a: dict, maps_b: dict, modes=None) -> np.ndarray:
    """Σ_t w_t L^{lmono} FT[p_t(x) q_t(x)] from leg maps: ``geometry.combine_legs`` (with
    ``modes``, a ``geometry.compact_modes(l_cut)``, only those modes, as a compact vector)."""
    return geometry.combine_legs(kernel, maps_a, maps_b, modes)


def apply(geometry, kernel, field_a=None, field_b=None) -> np.ndarray:
    """``∫ d²l/(2π)² k(l, L−l) a(l) b(L−l)``; with no fields, the integral of the kernel.

    With ``field_b is field_a`` (or no fields) the factor maps are shared between the legs.
    """
    cache_a = geometry.leg_maps([t.left for t in kernel], field_a)
    if field_b is field_a:
        cache_b = geometry.leg_maps([t.right for t in kernel], field_a, cache=cache_a)
    else:
        cache_b = geometry.leg_maps([t.right for t in kernel], field_b)
    return geometry.combine_legs(kernel, cache_a, cache_b)


def integrate(geometry, kernel) -> np.ndarray:
    """Real part of ``∫ d²l/(2π)² k(l, L−l)`` on the harmonic grid: ``geometry.kernel_integral``.

    A Casimir-form backend (the sphere) evaluates ``dot`` powers itself (without the
    cancellation of the expansion); for the others they are expanded here first."""
    if getattr(geometry, "kernel_form", "cartesian") != "casimir" and any(t.dot != (0, 0) for t in kernel):
        kernel = expand_dots(kernel, Factor("casimir", geometry.casimir))
    return geometry.kernel_integral(kernel)
