"""Exact FFT convolutions of separable mode-coupling kernels on the flat grid.

The flat backend of :meth:`~ksztri_infer.harmonic.HarmonicBackend.kernel_integral`,
``leg_maps`` and ``combine_legs`` (``docs/harmonic_backend.md``, "Estimator integrals";
the kernels themselves are :mod:`ksztri_infer.estimator.kernels`). A kernel is a sequence
of terms ``w L_x^a L_y^b p(l₁) q(l₂)`` whose factors ``p(l) = l_x^m l_y^n P(l)`` carry
``values`` (a real array on the half plane, even in l, or None for 1), ``mono = (m, n)``,
``key`` and ``degree``; each term of ``I(L) = ∫ d²l/(2π)² k(l, L − l)`` is one
convolution ``FT[p(x) q(x)](L)`` (``docs/conventions.md``), exact on the grid (no
aliasing into the output modes when the grid's Nyquist is at least lmax + Lmax/2). Odd
factors are transformed as ``i^{m+n} l_x^m l_y^n P`` (Hermitian, so their maps are real:
derivatives of the map of P), and the phase is divided out afterwards.

A term's ``lcasimir`` c multiplies it by |L|^{2c} (the flat Casimir; the sphere's is
L(L+1)). Terms that share an L-monomial, a phase and c are summed in real space before the one
forward transform; factor maps are computed once per call (cached by factor key), so
the number of transforms is (#distinct factors) + (#distinct L-monomial/phase groups).
"""

from __future__ import annotations

import threading
from collections import defaultdict
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .geometry import FlatSkyGeometry

__all__ = ["leg_maps", "combine", "apply", "integrate"]


def _harm_factor(geometry: FlatSkyGeometry, factor, field=None) -> np.ndarray:
    """Hermitian harmonic array ``i^deg l^mono · values [· field]``."""
    mx, my = factor.mono
    arr = np.ones(geometry.hshape) if factor.values is None else factor.values
    if mx or my:
        arr = arr * (1j**(mx + my)) * geometry.lxmap**mx * geometry.lymap**my
    if field is not None:
        arr = arr * field
    return arr


def leg_maps(geometry: FlatSkyGeometry, factors, field=None, cache=None) -> dict:
    """Real-space maps of ``factor · field`` for each distinct factor (one inverse FFT each)."""
    cache = {} if cache is None else cache
    for f in factors:
        if f.key not in cache:
            h = _harm_factor(geometry, f, field)
            # a product made here may be destroyed by the transform; factor values must not
            fresh = field is not None or any(f.mono)
            cache[f.key] = geometry.harm2map(h, check=False, overwrite=fresh)
    return cache


def _groups(kernel):
    groups = defaultdict(list)
    for t in kernel:
        deg = t.left.degree + t.right.degree
        # (-i)^deg = (-i)^(deg % 2) * (-1)^(deg // 2)
        sign = -1.0 if (deg // 2) % 2 else 1.0
        groups[(t.lmono, deg % 2, getattr(t, "lcasimir", 0))].append((t, sign))
    return groups


def combine(geometry: FlatSkyGeometry, kernel, maps_a: dict, maps_b: dict, modes=None) -> np.ndarray:
    """Σ_t w_t L^{lmono} FT[p_t(x) q_t(x)] from precomputed leg maps (one FFT per group).

    With ``modes`` (a :class:`~ksztri_infer.flatsky.compact.CompactModes` of ``geometry``)
    only those modes are computed, by pruned transforms, and returned as a compact vector.
    Returns a new array (callers may modify it in place).
    """
    if modes is not None:
        return _combine_compact(kernel, maps_a, maps_b, modes)
    out = None
    for (lmono, odd, cas), prod in _group_products(kernel, maps_a, maps_b):
        h = geometry.map2harm(prod, check=False)
        if odd:
            h *= -1j
        if lmono != (0, 0):
            h *= geometry.lxmap ** lmono[0] * geometry.lymap ** lmono[1]
        if cas:
            h *= geometry.lmap ** (2 * cas)
        if out is None:
            out = h
        else:
            out += h
    return np.zeros(geometry.hshape, dtype=complex) if out is None else out


def _group_products(kernel, maps_a: dict, maps_b: dict, scratch=None):
    """((lmono, odd, lcasimir), Σ_t w_t p_t q_t) per group of terms sharing L^{lmono}, parity
    and the power of |L|²; with
    ``scratch`` (an array of the maps' shape) every product is written into it, so each
    must be used before the next is asked for."""
    for key, items in _groups(kernel).items():
        prod = None
        for t, sign in items:
            w = t.weight * sign
            a, b = maps_a[t.left.key], maps_b[t.right.key]
            if prod is None:
                prod = a * b if scratch is None else np.multiply(a, b, out=scratch)
                if w != 1.0:
                    prod *= w
            else:
                prod += (a * b) * w if w != 1.0 else a * b
        yield key, prod


_SCRATCH = threading.local()


def _scratch(shape) -> np.ndarray:
    """A per-thread real work array of ``shape`` (products consumed at once: no allocation)."""
    buf = getattr(_SCRATCH, "buf", None)
    if buf is None or buf.shape != tuple(shape):
        buf = _SCRATCH.buf = np.empty(shape)
    return buf


def _combine_compact(kernel, maps_a: dict, maps_b: dict, modes) -> np.ndarray:
    out = np.zeros(modes.size, dtype=complex)
    scratch = _scratch(modes.geometry.shape)
    for (lmono, odd, cas), prod in _group_products(kernel, maps_a, maps_b, scratch):
        h = modes.forward(prod)
        if odd:
            h *= -1j
        if lmono != (0, 0):
            h *= modes.lx ** lmono[0] * modes.ly ** lmono[1]
        if cas:
            h *= (modes.lx ** 2 + modes.ly ** 2) ** cas
        out += h
    return out


def apply(geometry: FlatSkyGeometry, kernel, field_a=None, field_b=None) -> np.ndarray:
    """``∫ d²l/(2π)² k(l, L−l) a(l) b(L−l)``; with no fields, the integral of the kernel.

    With ``field_b is field_a`` (or no fields) the factor maps are shared between the legs.
    """
    cache_a = leg_maps(geometry, [t.left for t in kernel], field_a)
    if field_b is field_a:
        cache_b = leg_maps(geometry, [t.right for t in kernel], field_a, cache=cache_a)
    else:
        cache_b = leg_maps(geometry, [t.right for t in kernel], field_b)
    return combine(geometry, kernel, cache_a, cache_b)


def integrate(geometry: FlatSkyGeometry, kernel) -> np.ndarray:
    """Real part of ``∫ d²l/(2π)² k(l, L−l)`` on the half plane (kernels here are real)."""
    return apply(geometry, kernel).real
