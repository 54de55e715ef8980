"""Index helpers for alms in healpy ordering (``docs/sphere.md``, "Backend (CarGeometry)").

An alm array of band-limit ``lmax`` (``mmax = lmax``) holds the a_ℓm with 0 ≤ m ≤ ℓ ≤ lmax,
m-major: index(ℓ, m) = m (2 lmax + 1 − m) / 2 + ℓ, so the m = 0 entries are the first
lmax + 1 and ``a_ℓ,−m = (−1)^m a*_ℓm`` is implied (real maps). Every helper here is
vectorised (index arithmetic on whole arrays, no loop over multipoles).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["nalm", "lmax_of", "alm_index", "lm_arrays", "multiplicity", "transfer_index", "transfer"]


def nalm(lmax: int) -> int:
    """Number of alms of band-limit ``lmax``: (lmax + 1)(lmax + 2)/2."""
    lmax = int(lmax)
    return (lmax + 1) * (lmax + 2) // 2


def lmax_of(n: int) -> int:
    """The band-limit of an alm array of ``n`` elements (ValueError if ``n`` is no such size)."""
    lmax = int(round((np.sqrt(8 * int(n) + 1) - 3) / 2))
    if nalm(lmax) != int(n):
        raise ValueError(f"{n} elements are not an alm array of any band-limit (need (l+1)(l+2)/2)")
    return lmax


def alm_index(ell, m, lmax: int) -> np.ndarray:
    """Healpy index of (ℓ, m) for band-limit ``lmax`` (arrays broadcast; 0 ≤ m ≤ ℓ ≤ lmax)."""
    ell, m = np.asarray(ell, dtype=np.int64), np.asarray(m, dtype=np.int64)
    return m * (2 * int(lmax) + 1 - m) // 2 + ell


@lru_cache(maxsize=16)
def _lm(lmax: int):
    lmax = int(lmax)
    # block m holds ℓ = m … lmax (lmax + 1 − m entries) and starts at index(m, m)
    ms = np.arange(lmax + 1)
    counts = lmax + 1 - ms
    m = np.repeat(ms, counts)
    ell = np.arange(nalm(lmax)) - np.repeat(alm_index(ms, ms, lmax) - ms, counts)
    for a in (ell, m):
        a.setflags(write=False)
    return ell, m


def lm_arrays(lmax: int) -> tuple[np.ndarray, np.ndarray]:
    """(ℓ, m) of every element of an alm array of band-limit ``lmax`` (int64, read-only)."""
    return _lm(int(lmax))


@lru_cache(maxsize=16)
def multiplicity(lmax: int) -> np.ndarray:
    """Modes each alm stands for: 1 for m = 0, 2 for m > 0 (m and −m); float, read-only, cached."""
    out = np.where(lm_arrays(lmax)[1] == 0, 1.0, 2.0)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=16)
def transfer_index(lmax_from: int, lmax_to: int) -> tuple[np.ndarray, np.ndarray]:
    """(target indices, source indices) of the (ℓ, m) both band-limits hold (ℓ ≤ min);
    read-only, cached."""
    ell, m = lm_arrays(int(lmax_to))
    keep = np.nonzero(ell <= int(lmax_from))[0]
    src = alm_index(ell[keep], m[keep], int(lmax_from))
    for a in (keep, src):
        a.setflags(write=False)
    return keep, src


def transfer(alm: np.ndarray, lmax_from: int, lmax_to: int) -> np.ndarray:
    """``alm`` (band-limit ``lmax_from``) cropped or zero-padded to ``lmax_to`` (a new array)."""
    alm = np.asarray(alm)
    if alm.shape[-1] != nalm(lmax_from):
        raise ValueError(f"alm has {alm.shape[-1]} elements, expected {nalm(lmax_from)} (lmax {lmax_from})")
    out = np.zeros(alm.shape[:-1] + (nalm(lmax_to),), dtype=alm.dtype)
    dst, src = transfer_index(lmax_from, lmax_to)
    out[..., dst] = alm[..., src]
    return out
