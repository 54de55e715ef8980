"""Numerics on sets of harmonic modes that every harmonic backend shares.

A backend (``flatsky``, ``sphere``) describes its harmonic grid by ``lmap`` (the multipole
of each element), ``multiplicity`` (the modes each element stands for) and ``hshape``
(``docs/harmonic_backend.md``); the ℓ binning of such a grid, the mixing of white fields
into correlated ones and the choice of transform-friendly sizes are the same arithmetic
on either. Depends on numpy only, so the backends may import it (``docs/architecture.md``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["smooth_integer", "mix_fields", "binning_setup", "BinningMethods", "dot_monomials"]

#: one dot product in Casimirs, L·l₁ = (L² + λ₁ − λ₂)/2 and L·l₂ = (L² + λ₂ − λ₁)/2:
#: (weight, power of L², power of λ₁, power of λ₂) per monomial
_DOT = {0: ((0.5, 1, 0, 0), (0.5, 0, 1, 0), (-0.5, 0, 0, 1)),
        1: ((0.5, 1, 0, 0), (0.5, 0, 0, 1), (-0.5, 0, 1, 0))}


def dot_monomials(dot) -> list:
    """(L·l₁)^a (L·l₂)^b, ``dot = (a, b)``, as Casimir monomials (weight, c, i, j) meaning
    weight · (L²)^c λ₁^i λ₂^j (exact on the plane, and on the sphere with ℓ² → ℓ(ℓ+1))."""
    monos = [(1.0, 0, 0, 0)]
    for side, power in enumerate(dot):
        for _ in range(int(power)):
            monos = [(a * v, k + dk, i + di, j + dj)
                     for (a, k, i, j) in monos for (v, dk, di, dj) in _DOT[side]]
    return monos


def smooth_integer(n: float, primes=(2, 3, 5), even: bool = False, tol: float = 0.0) -> int:
    """Smallest integer ≥ max(2, n − tol) (even, if asked) whose prime factors are all in
    ``primes`` (transform-friendly sizes)."""
    n = max(2, int(np.ceil(n - tol)))
    while True:
        if not even or n % 2 == 0:
            m = n
            for p in primes:
                while m % p == 0:
                    m //= p
            if m == 1:
                return n
        n += 1


def mix_fields(coef, whites) -> list:
    """Σ_j coef[i][j] · whites[j] for every row i (correlated fields from white ones)."""
    out = []
    for row in coef:
        acc = row[0] * whites[0]
        for c, white in zip(row[1:], whites[1:]):
            acc += c * white
        out.append(acc)
    return out


def binning_setup(geometry, edges, mode_mask=None) -> dict:
    """The attributes of an ℓ binning of ``geometry``'s elements in
    ``edges[i] ≤ ℓ < edges[i+1]``: ``edges``, ``_sel``, ``_idx``, ``_w`` (multiplicities),
    ``counts`` (modes per bin) and ``mode_centers`` (their mean ℓ, NaN when empty)."""
    edges = np.asarray(edges, dtype=float)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bin edges must be a strictly increasing 1D array, got {edges!r}")
    lmap = geometry.lmap
    idx = np.digitize(lmap, edges) - 1
    idx[(lmap < edges[0]) | (lmap >= edges[-1])] = -1
    sel = idx >= 0
    if mode_mask is not None:
        mm = np.asarray(mode_mask, dtype=bool)
        if mm.shape != tuple(geometry.hshape):
            raise ValueError(f"mode_mask has shape {mm.shape}, expected {tuple(geometry.hshape)}")
        sel &= mm
    flat_idx = idx[sel]
    weights = geometry.multiplicity[sel]
    counts = np.bincount(flat_idx, weights=weights, minlength=edges.size - 1)
    lsum = np.bincount(flat_idx, weights=weights * lmap[sel], minlength=edges.size - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        centers = lsum / counts
    return {"edges": edges, "_sel": sel, "_idx": flat_idx, "_w": weights, "counts": counts,
            "mode_centers": centers}


class BinningMethods:
    """``centers``, ``nbins``, ``bin`` and ``spectrum`` of a binning whose attributes are
    those of :func:`binning_setup` (and ``geometry``)."""

    @property
    def centers(self) -> np.ndarray:
        """Arithmetic bin centres (edges[i] + edges[i+1]) / 2."""
        return 0.5 * (self.edges[1:] + self.edges[:-1])

    @property
    def nbins(self) -> int:
        return self.edges.size - 1

    def bin(self, field) -> np.ndarray:
        """Multiplicity-weighted mean of a real field on the harmonic grid per bin (NaN for
        empty bins)."""
        vals = np.asarray(field)[self._sel]
        s = np.bincount(self._idx, weights=self._w * vals, minlength=self.nbins)
        with np.errstate(invalid="ignore", divide="ignore"):
            return s / self.counts

    def spectrum(self, ha: np.ndarray, hb: np.ndarray | None = None) -> np.ndarray:
        """Binned (cross-)power ``geometry.power(ha, hb)`` of two harmonic fields."""
        return self.bin(self.geometry.power(ha, hb))
