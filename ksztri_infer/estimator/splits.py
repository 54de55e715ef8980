"""Cross-split ("noise-free") K spectra (Madhavacheril et al. 2020).

See ``docs/estimator.md``, "Cross-split spectra".

With m ≥ 4 splits of independent noise, the cross-only spectrum uses only K's built
from distinct splits,

    C^×_L = 1/(m(m−1)(m−2)(m−3)) Σ_{i,j,k,l all distinct} C[X_ij, Y_kl],

X_ij = K(A_i, B_j), Y_kl = K(C_k, D_l). By inclusion–exclusion over coincident indices,

    Σ_distinct = C[X_×, Y_×] − Σ_i C[X_{i·} + X_{·i}, Y_{i·} + Y_{·i}]
                 + Σ_{i≠j} (C[X_ij, Y_ij] + C[X_ij, Y_ji])

with X_× = Σ_{i≠j} X_ij and row/column sums X_{i·} = Σ_{j≠i} X_ij, X_{·i} = Σ_{j≠i} X_ji.
For symmetric X, Y this is C[K_×,K_×] − 4 Σ_i C[K_{×i},K_{×i}] + 2 Σ_{i≠j} C[K_ij,K_ij].

A symmetric set (the same maps in both legs of a symmetric estimator) costs m inverse
transforms and m(m−1)/2 forward ones; a mixed set (e.g. data × sim legs for RDN0)
reuses precomputed leg maps and costs m(m−1) forward transforms.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_SPLITS", "filter_splits", "SplitKSet", "cross_split_power", "cross_split_spectrum"]

MIN_SPLITS = 4


def _check_count(n: int, name: str):
    if n < MIN_SPLITS:
        raise ValueError(f"{name}: the cross-split estimator needs at least {MIN_SPLITS} splits, got {n}")


def filter_splits(est, splits, leg: str = "a", name: str = "split") -> list:
    """Filtered real-space leg maps of each split (one set of inverse transforms each)."""
    return [est.filter_leg(t, leg, f"{name}[{i}]") for i, t in enumerate(splits)]


class SplitKSet:
    """The K_ij = K(A_i, B_j), i ≠ j, of one estimator over m splits (working grid).

    Build with :meth:`from_splits` (harmonic split maps) or :meth:`from_maps` (filtered
    leg maps from :func:`filter_splits`, to reuse them, e.g. the data's across sims).
    """

    def __init__(self, est, pairs: dict, m: int, symmetric: bool):
        self.est = est
        self.m = m
        self.symmetric = symmetric
        self._pairs = pairs

    @classmethod
    def from_maps(cls, est, maps_a: list, maps_b: list | None = None, symmetric: bool | None = None):
        """K_ij from filtered leg maps; ``maps_b=None`` means the same maps in leg B."""
        m = len(maps_a)
        _check_count(m, "maps_a")
        if maps_b is not None and len(maps_b) != m:
            raise ValueError(f"maps_b has {len(maps_b)} splits, maps_a has {m}")
        if symmetric is None:
            symmetric = maps_b is None and est.legs.same
        if symmetric and not est.legs.same:
            raise ValueError("a symmetric split set needs an estimator with identical legs")
        mb = maps_a if maps_b is None else maps_b
        pairs = {}
        for i in range(m):
            for j in range(m):
                if i == j or (symmetric and j < i):
                    continue
                pairs[(i, j)] = est.combine(maps_a[i], mb[j])
        return cls(est, pairs, m, symmetric)

    @classmethod
    def from_splits(cls, est, splits_a, splits_b=None):
        """K_ij from harmonic split maps (input grid) of legs A and B (default B = A)."""
        _check_count(len(splits_a), "splits_a")
        maps_a = filter_splits(est, splits_a, "a", "splits_a")
        if splits_b is None and est.legs.same:
            # leg B's factors are leg A's: share the maps
            return cls.from_maps(est, maps_a, None)
        if splits_b is None:
            splits_b = splits_a
        _check_count(len(splits_b), "splits_b")
        if len(splits_b) != len(splits_a):
            raise ValueError(f"splits_b has {len(splits_b)} splits, splits_a has {len(splits_a)}")
        maps_b = filter_splits(est, splits_b, "b", "splits_b")
        return cls.from_maps(est, maps_a, maps_b, symmetric=False)

    def pair(self, i: int, j: int) -> np.ndarray:
        """K_ij on the working grid."""
        if i == j:
            raise ValueError("cross-split pairs need i ≠ j")
        if self.symmetric and j < i:
            i, j = j, i
        return self._pairs[(i, j)]

    def transposed(self) -> SplitKSet:
        """The set K'_ij = K_ji (e.g. K(s_i, d_j) from K(d_j, s_i) for a symmetric estimator)."""
        if self.symmetric:
            return self
        return SplitKSet(self.est, {(j, i): v for (i, j), v in self._pairs.items()}, self.m, False)

    def total(self) -> np.ndarray:
        """X_× = Σ_{i≠j} X_ij."""
        tot = sum(self._pairs.values())
        return 2 * tot if self.symmetric else tot

    def row(self, i: int) -> np.ndarray:
        """X_{i·} = Σ_{j≠i} X_ij."""
        return sum(self.pair(i, j) for j in range(self.m) if j != i)

    def col(self, i: int) -> np.ndarray:
        """X_{·i} = Σ_{j≠i} X_ji."""
        return self.row(i) if self.symmetric else sum(self.pair(j, i) for j in range(self.m) if j != i)


def _re(a, b):
    return (a * np.conj(b)).real


def cross_split_power(x: SplitKSet, y: SplitKSet | None = None) -> np.ndarray:
    """2D cross-only power C^×(L) on the working grid's half plane (Re[·]/A convention)."""
    y = x if y is None else y
    if x.m != y.m:
        raise ValueError(f"split sets have different numbers of splits ({x.m} and {y.m})")
    if x.est.work.shape != y.est.work.shape:
        raise ValueError("split sets live on different working grids")
    m = x.m
    work = x.est.work
    tot = _re(x.total(), y.total())
    if x.symmetric and y.symmetric:
        for i in range(m):
            tot -= 4 * _re(x.row(i), y.row(i))
        for i in range(m):
            for j in range(i + 1, m):
                tot += 4 * _re(x.pair(i, j), y.pair(i, j))
    else:
        for i in range(m):
            tot -= _re(x.row(i) + x.col(i), y.row(i) + y.col(i))
        for i in range(m):
            for j in range(m):
                if i != j:
                    tot += _re(x.pair(i, j), y.pair(i, j) + y.pair(j, i))
    return tot / (work.area * m * (m - 1) * (m - 2) * (m - 3))


def cross_split_spectrum(x: SplitKSet, y: SplitKSet | None = None, edges=None, binner=None):
    """Binned cross-only spectrum; give ``edges`` or a binner of the working grid
    (``est.work.binner(edges)``)."""
    if binner is None:
        if edges is None:
            raise ValueError("give bin edges or a binner")
        binner = x.est.work.binner(edges)
    if binner.geometry.shape != x.est.work.shape:
        raise ValueError("the binner must be built on the estimator's working grid (est.work)")
    return binner.bin(cross_split_power(x, y))
