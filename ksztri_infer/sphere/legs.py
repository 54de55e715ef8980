"""Quadratic-estimator legs and kernel integrals on the sphere (``docs/sphere.md``).

The curved-sky ``leg_maps``, ``combine_legs`` and ``kernel_integral`` of the harmonic
protocol (``docs/harmonic_backend.md``, "Estimator integrals"). Kernels are those of
``ksztri_infer.estimator.kernels`` restricted to the sphere's ``kernel_form = "casimir"``:
every factor has ``mono == (0, 0)`` and isotropic ``values`` (an alm-grid array that
depends on ℓ only, or None = 1), every term ``lmono == (0, 0)`` and a Casimir power
``lcasimir`` = c: the term is w · [L(L+1)]^c · p(ℓ₁) q(ℓ₂).

* ``leg_maps``: one alm2map of ``values · field`` per factor key. Without a field the leg
  is ``values`` times the alms of a delta function at the north pole,
  Y*_ℓm(ẑ) = √((2ℓ+1)/4π) δ_m0: the map of the correlation function ξ_p(θ) of the docs.
* ``combine_legs``: Σ_t w_t p_t q_t in map space per Casimir power, ONE map2alm per power
  at the output band-limit (the grid's ``out_lmax``, or the compact modes' ℓ cut), times
  [L(L+1)]^c, padded to the grid's alms. The map2alm is the quadrature projection
  (``map2harm(quadrature=True)``: on the full sky exact on
  :meth:`CarGeometry.estimator_grid`, whose N > 2 lmax + Lmax rows integrate Y*_LM p q
  exactly; pixell's default 2d analysis would treat the product as band-limited to L).
* ``kernel_integral``: the exact Wigner-3j sum by Gauss–Legendre quadrature
  (:func:`.quadrature.kernel_integral_1d`; terms with dot products ``Term.dot`` through
  :func:`.dots.dot_kernel_integral_1d`, spin-1 where the Casimir expansion would cancel),
  spread to every m (0 beyond ``out_lmax``).
"""

from __future__ import annotations

import numpy as np

from . import alm as almlib
from .dots import dot_kernel_integral_1d
from .quadrature import kernel_integral_1d

__all__ = ["leg_maps", "combine_legs", "kernel_integral", "isotropic_values", "factor_values"]


def _check_factor(factor):
    if tuple(factor.mono) != (0, 0):
        raise ValueError(f"factor {factor.name!r} has l-monomial {tuple(factor.mono)}; the sphere backend "
                         "(kernel_form 'casimir') takes isotropic factors with mono (0, 0) only")


def leg_maps(geometry, factors, field=None, cache=None) -> dict:
    """Maps of ``values · field`` (``field`` None: the pole delta, module doc) for each factor
    key missing from ``cache``; returns ``cache``."""
    cache = {} if cache is None else cache
    lmax = geometry.lmax
    for f in factors:
        if f.key in cache:
            continue
        _check_factor(f)
        values = factor_values(geometry, f)
        if field is None:
            h = np.zeros(geometry.hshape, dtype=np.complex128)
            ell = np.arange(lmax + 1)
            h[: lmax + 1] = values[: lmax + 1] * np.sqrt((2 * ell + 1) / (4 * np.pi))
        else:
            h = (np.take(values, geometry.lmap_int) if values.size == lmax + 1 else values) * field
        cache[f.key] = geometry.harm2map(h, check=False)
    return cache


def factor_values(geometry, f) -> np.ndarray:
    """A factor's values: on the factor grid (ℓ = 0 … lmax, ``geometry.factor_lmap``), or an
    alm-grid array (``hshape``); None = 1 on the factor grid."""
    if f.values is None:
        return np.ones(geometry.lmax + 1)
    values = np.asarray(f.values)
    if values.shape not in ((geometry.lmax + 1,), tuple(geometry.hshape)):
        raise ValueError(f"factor {f.name!r} has shape {values.shape}, expected ({geometry.lmax + 1},) "
                         f"(the factor grid) or {tuple(geometry.hshape)} (the alms)")
    return values


def _groups(kernel, maps_a, maps_b) -> dict:
    """{c: Σ_t w_t p_t(n̂) q_t(n̂)} over the terms of Casimir power c."""
    groups = {}
    for t in kernel:
        if tuple(getattr(t, "dot", (0, 0))) != (0, 0):
            raise ValueError("leg maps multiply the Casimir expansion of dot products "
                             "(estimator recon_kernel), not symbolic Term.dot powers")
        if tuple(t.lmono) != (0, 0):
            raise ValueError(f"term with L-monomial {tuple(t.lmono)}: the sphere backend takes lmono (0, 0) "
                             "and Casimir powers (Term.lcasimir) only")
        c = int(getattr(t, "lcasimir", 0))
        # float64 products (legs may be stored in float32: measure.kspectra.KPair)
        prod = np.multiply(maps_a[t.left.key], maps_b[t.right.key], dtype=np.float64)
        if t.weight != 1.0:
            prod *= t.weight
        if c in groups:
            groups[c] += prod
        else:
            groups[c] = np.asarray(prod)
    return groups


def combine_legs(geometry, kernel, maps_a: dict, maps_b: dict, modes=None) -> np.ndarray:
    """Σ_t w_t [L(L+1)]^{c_t} a_LM[p_t q_t] from leg maps: the geometry's alm array (zero
    beyond ``out_lmax``), or with ``modes`` (a ``compact_modes``) the compact vector."""
    if modes is not None:
        lout = modes.lmax_out
    else:
        lout = geometry.lmax if geometry.out_lmax is None else geometry.out_lmax
    ell = almlib.lm_arrays(lout)[0].astype(float)
    out = np.zeros(almlib.nalm(lout), dtype=np.complex128)
    for c, prod in sorted(_groups(kernel, maps_a, maps_b).items()):
        h = geometry.map2harm(prod, check=False, lmax=lout, quadrature=True, overwrite=True)
        if c:
            h *= (ell * (ell + 1.0)) ** c
        out += h
    if modes is not None or lout == geometry.lmax:
        return out
    return almlib.transfer(out, lout, geometry.lmax)


def isotropic_values(geometry, values, name: str = "factor"):
    """The ℓ-indexed 1D array (ℓ = 0 … lmax) of an isotropic alm-grid array (its m = 0
    entries), checked on a strided sample of every m; None stays None (= 1)."""
    if values is None:
        return None
    values = np.asarray(values)
    if values.shape != tuple(geometry.hshape):
        raise ValueError(f"{name} has shape {values.shape}, expected {tuple(geometry.hshape)}")
    if np.iscomplexobj(values):
        raise ValueError(f"{name} must be real")
    p = values[: geometry.lmax + 1]
    idx = np.unique(np.linspace(0, values.size - 1, min(values.size, 4097)).astype(np.int64))
    ref = p[geometry.lmap[idx].astype(np.int64)]
    if not np.allclose(values[idx], ref, rtol=1e-10, atol=1e-300):
        raise ValueError(f"{name} is not isotropic (its values depend on m): the sphere backend's "
                         "kernels take functions of ℓ only")
    return p


def kernel_integral(geometry, kernel) -> np.ndarray:
    """I_L of ``kernel`` (module doc) at every alm's L ≤ ``out_lmax`` (0 beyond), real."""
    lout = geometry.lmax if geometry.out_lmax is None else geometry.out_lmax
    seen, terms = {}, []
    for t in kernel:
        if tuple(t.lmono) != (0, 0):
            raise ValueError(f"term with L-monomial {tuple(t.lmono)}: the sphere backend takes lmono (0, 0) "
                             "and Casimir powers (Term.lcasimir) only")
        pq = []
        for f in (t.left, t.right):
            _check_factor(f)
            if f.values is None:
                pq.append(None)
                continue
            if id(f.values) not in seen:
                values = factor_values(geometry, f)
                seen[id(f.values)] = (values if values.size == geometry.lmax + 1
                                      else isotropic_values(geometry, values, f"factor {f.name!r}"))
            pq.append(seen[id(f.values)])
        terms.append((float(t.weight), int(getattr(t, "lcasimir", 0)), tuple(getattr(t, "dot", (0, 0))),
                      pq[0], pq[1]))
    if any(t[2] != (0, 0) for t in terms):
        il = dot_kernel_integral_1d(terms, lout, geometry.lmax)
    else:
        il = kernel_integral_1d([(w, c, p, q) for w, c, _, p, q in terms], lout, lmax=geometry.lmax)
    full = np.zeros(geometry.lmax + 1)
    full[: min(lout, geometry.lmax) + 1] = il[: geometry.lmax + 1]
    return np.take(full, geometry.lmap_int)
