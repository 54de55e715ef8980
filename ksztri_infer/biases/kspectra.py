"""K spectra of an estimator pair ⟨K^{AB} K^{CD}⟩ from filtered leg maps.

A :class:`KPair` holds the AB and CD estimators (the same object when the legs agree),
the leg map types (variants) ``(A, B, C, D)`` and the L binning. ``filter(maps)`` turns
harmonic split maps ``{variant: [m maps]}`` into :class:`Filtered` leg maps (one set of
inverse transforms per leg type, shared between legs of the same variant and
estimator); every K(x, y) of the bias terms is then built from filtered maps only:

* cross-split spectra C^×[X, Y] over sets X_ij = K(x_i, y_j), i ≠ j
  (:func:`~ksztri_infer.estimator.cross_split_power`);
* "auto" spectra of K from split-averaged (coadded) maps, C[K(x̄, ȳ), K(x̄, ȳ)].

Spectra are binned 2D powers Re[K K'*]/A of the working grid (``docs/measurement.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimator import SplitKSet, cross_split_power
from ..flatsky.spectra import Binner

__all__ = ["KPair", "Filtered"]


def _mean_maps(maps: list) -> dict:
    out = {}
    for k in maps[0]:
        out[k] = sum(mp[k] for mp in maps) / len(maps)
    return out


@dataclass
class Filtered:
    """Filtered leg maps of one map set: ``legs[(e, leg)]`` is a list over splits of
    factor-map dicts for estimator ``e`` ('ab' or 'cd') and leg 'a'/'b'; ``coadd`` the same
    for the split average."""

    legs: dict
    coadd: dict
    m: int


class KPair:
    """The AB and CD estimators of a measurement with their leg variants and binning."""

    def __init__(self, est_ab, est_cd, legs, L_edges, mode_mask=None):
        legs = tuple(legs)
        if len(legs) != 4:
            raise ValueError(f"legs must name four map types (A, B, C, D), got {legs!r}")
        if est_ab.work.shape != est_cd.work.shape:
            raise ValueError("the AB and CD estimators must share a working grid")
        self.est = {"ab": est_ab, "cd": est_cd}
        self.legs = legs
        self.variant = {
            ("ab", "a"): legs[0],
            ("ab", "b"): legs[1],
            ("cd", "a"): legs[2],
            ("cd", "b"): legs[3],
        }
        self.binner = Binner(est_ab.work, np.asarray(L_edges, float), mode_mask)
        self.same_cd = est_cd is est_ab and legs[:2] == legs[2:]
        self.work = est_ab.work
        self.lsel = self.work.lmap <= float(np.asarray(L_edges)[-1])

    @property
    def variants(self) -> list:
        return list(dict.fromkeys(self.legs))

    def symmetric(self, e: str) -> bool:
        """K^e(x, y) = K^e(y, x) for this estimator (identical leg filters and variants)."""
        va, vb = self.variant[(e, "a")], self.variant[(e, "b")]
        return va == vb and self.est[e].legs.same

    # ------------------------------------------------------------------ filtering
    def filter(self, maps: dict, name: str = "map") -> Filtered:
        """Filtered leg maps of harmonic split maps ``{variant: [m maps]}``."""
        missing = [v for v in self.variants if v not in maps]
        if missing:
            raise ValueError(f"maps lack leg variant(s) {missing}")
        m = len(maps[self.variants[0]])
        legs, coadd = {}, {}
        caches = {}
        for (e, leg), v in self.variant.items():
            if e == "cd" and self.same_cd:
                legs[(e, leg)] = legs[("ab", leg)]
                coadd[(e, leg)] = coadd[("ab", leg)]
                continue
            est = self.est[e]
            out = []
            for i in range(m):
                # share maps between legs of one estimator that see the same variant
                cache = caches.setdefault((id(est), v, i), {})
                out.append(est.filter_leg(maps[v][i], leg, f"{name}[{v}][{i}]", cache=cache))
            legs[(e, leg)] = out
            coadd[(e, leg)] = _mean_maps(out)
        return Filtered(legs, coadd, m)

    # ------------------------------------------------------------------ K products
    def kset(self, e: str, x: Filtered, y: Filtered) -> SplitKSet:
        """X_ij = K^e(x_i, y_j) for i ≠ j (symmetric storage when x is y and K^e is)."""
        est = self.est[e]
        if x is y and self.symmetric(e):
            return SplitKSet.from_maps(est, x.legs[(e, "a")], None, symmetric=True)
        return SplitKSet.from_maps(est, x.legs[(e, "a")], y.legs[(e, "b")], symmetric=False)

    def kset_pair(self, e: str, x: Filtered, y: Filtered):
        """(K^e(x, y), K^e(y, x)) sets, the second as a transpose when K^e is symmetric."""
        xy = self.kset(e, x, y)
        yx = xy.transposed() if self.symmetric(e) else self.kset(e, y, x)
        return xy, yx

    def kcoadd(self, e: str, x: Filtered, y: Filtered) -> np.ndarray:
        """K^e(x̄, ȳ) on the working grid."""
        return self.est[e].combine(x.coadd[(e, "a")], y.coadd[(e, "b")])

    # ------------------------------------------------------------------ spectra
    def cross(self, X: SplitKSet, Y: SplitKSet) -> np.ndarray:
        """Binned C^×[X, Y]."""
        return self.binner.bin(cross_split_power(X, Y))

    def auto(self, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
        """Binned Re[K_x K_y*]/A."""
        return self.binner.bin((kx * np.conj(ky)).real / self.work.area)

    # ------------------------------------------------------------------ compact K
    def compact(self, kset: SplitKSet) -> np.ndarray:
        """The K_ij of a set at |L| ≤ L_edges[-1], shape (n_pairs, n_modes), for caching."""
        return np.stack([kset.pair(i, j)[self.lsel] for (i, j) in sorted(kset._pairs)])

    def expand(self, compact: np.ndarray, template: SplitKSet) -> dict:
        """Inverse of :meth:`compact`: ``{(i, j): working-grid array}`` with the keys of
        ``template``."""
        out = {}
        for row, key in zip(compact, sorted(template._pairs)):
            full = np.zeros(self.work.hshape, dtype=complex)
            full[self.lsel] = row
            out[key] = full
        return out

    def expand_one(self, row: np.ndarray) -> np.ndarray:
        full = np.zeros(self.work.hshape, dtype=complex)
        full[self.lsel] = row
        return full

    @staticmethod
    def minus(kset: SplitKSet, pairs: dict) -> SplitKSet:
        """The set K_ij − M_ij (mean-field subtraction)."""
        return SplitKSet(kset.est, {k: v - pairs[k] for k, v in kset._pairs.items()}, kset.m, kset.symmetric)
