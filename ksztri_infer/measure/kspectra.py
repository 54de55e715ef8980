"""K spectra of an estimator pair ⟨K^{AB} K^{CD}⟩ from filtered leg maps.

A :class:`KPair` holds the AB and CD estimators (the same object when the legs agree),
the leg map types (variants) ``(A, B, C, D)`` and the L binning. ``filter(maps)`` turns
harmonic split maps ``{variant: [m maps]}`` into :class:`Filtered` leg maps (one set of
inverse transforms per leg type, shared between legs of the same variant and
estimator); every K(x, y) of the bias terms is then built from filtered maps only:

* cross-split spectra C^×[X, Y] over sets X_ij = K(x_i, y_j), i ≠ j
  (:func:`~ksztri_infer.estimator.cross_split_power` on *compact* K's: only the modes
  |L| ≤ L_edges[-1], ``work.compact_modes``; on the flat grid a pruned forward transform
  of each product);
* "auto" spectra of K from split-averaged (coadded) maps, C[K(x̄, ȳ), K(x̄, ȳ)].

Spectra are binned 2D powers Re[K K'*]/A of the working grid (``docs/measurement.md``);
the grid is used through the harmonic-backend protocol (``docs/harmonic_backend.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimator import SplitKSet, cross_split_power

__all__ = ["KPair", "Filtered", "leg_dtype_for"]


def leg_dtype_for(geometry):
    """The leg-map dtype of a measurement on ``geometry``: float32 on the sphere (KPair
    doc), None (the estimator's float64, bit-identical as before) on the flat grid."""
    return np.float32 if getattr(geometry, "kernel_form", "cartesian") == "casimir" else None


def _mean_maps(maps: list) -> dict:
    out = {}
    for k in maps[0]:
        acc = maps[0][k].copy()
        for mp in maps[1:]:
            acc += mp[k]
        acc *= 1.0 / len(maps)
        out[k] = acc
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
    """The AB and CD estimators of a measurement with their leg variants and binning.

    ``leg_dtype``: the dtype the filtered leg maps are kept in (None: as the estimator
    makes them). The measurement on CAR keeps them in float32 (:func:`leg_dtype_for`):
    the leg maps are the bulk of its memory — the data, s and s' legs of every split on
    the working grid — and each product of two legs is then formed in float32 and
    analysed in float64, a relative error ~1e-7 on every K, far below the Monte-Carlo
    error of any bias term (``docs/sphere.md``, "Curved measurement cost")."""

    def __init__(self, est_ab, est_cd, legs, L_edges, mode_mask=None, leg_dtype=None):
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
        self.binner = est_ab.work.binner(np.asarray(L_edges, float), mode_mask)
        self.same_cd = est_cd is est_ab and legs[:2] == legs[2:]
        self.work = est_ab.work
        self.leg_dtype = None if leg_dtype is None else np.dtype(leg_dtype)
        self.modes = self.work.compact_modes(float(np.asarray(L_edges)[-1]))
        # the binner's bins for compact vectors of those modes
        self._compact_binner = self.binner.on_modes(self.modes)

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
        legs = {}
        caches = {}
        for (e, leg), v in self.variant.items():
            if e == "cd" and self.same_cd:
                legs[(e, leg)] = legs[("ab", leg)]
                continue
            est = self.est[e]
            out = []
            for i in range(m):
                # share maps between legs of one estimator that see the same variant
                cache = caches.setdefault((id(est), v, i), {})
                out.append(est.filter_leg(maps[v][i], leg, f"{name}[{v}][{i}]", cache=cache))
                if self.leg_dtype is not None:  # each new map at once: one float64 map at a time
                    for k, mp in cache.items():
                        cache[k] = np.asarray(mp, dtype=self.leg_dtype)
            legs[(e, leg)] = out
        # split averages, once per set of shared (by then complete) factor-map dicts
        coadd, done = {}, {}
        for k, out in legs.items():
            key = tuple(id(mp) for mp in out)
            if key not in done:
                done[key] = _mean_maps(out)
            coadd[k] = done[key]
        return Filtered(legs, coadd, m)

    # ------------------------------------------------------------------ K products
    # K's are kept *compact*: only the modes |L| ≤ L_edges[-1] that the spectra use (a few
    # hundred of the grid's), so the split combinations and bins cost nothing next to FFTs.
    def _k(self, est, maps_a, maps_b) -> np.ndarray:
        return est.combine(maps_a, maps_b, self.modes)

    def kset(self, e: str, x: Filtered, y: Filtered) -> SplitKSet:
        """X_ij = K^e(x_i, y_j), i ≠ j, compact (symmetric storage when x is y and K^e is)."""
        est = self.est[e]
        sym = x is y and self.symmetric(e)
        a, b = x.legs[(e, "a")], (x.legs[(e, "a")] if sym else y.legs[(e, "b")])
        m = len(a)
        if m < 4 or len(b) != m:
            raise ValueError(f"the cross-split estimator needs ≥ 4 splits in both legs, got {m} and {len(b)}")
        pairs = {}
        for i in range(m):
            for j in range(m):
                if i != j and not (sym and j < i):
                    pairs[(i, j)] = self._k(est, a[i], b[j])
        return SplitKSet(est, pairs, m, sym)

    def kset_pair(self, e: str, x: Filtered, y: Filtered):
        """(K^e(x, y), K^e(y, x)) sets, the second as a transpose when K^e is symmetric."""
        xy = self.kset(e, x, y)
        yx = xy.transposed() if self.symmetric(e) else self.kset(e, y, x)
        return xy, yx

    def kcoadd(self, e: str, x: Filtered, y: Filtered) -> np.ndarray:
        """K^e(x̄, ȳ), compact."""
        return self._k(self.est[e], x.coadd[(e, "a")], y.coadd[(e, "b")])

    def kcoadd_both(self, x: Filtered, y: Filtered):
        """K^{AB}(x̄, ȳ), K^{AB}(ȳ, x̄), K^{CD}(x̄, ȳ), K^{CD}(ȳ, x̄), compact; a K(ȳ, x̄) is
        the K(x̄, ȳ) itself when the estimator is symmetric, and CD reuses AB when the two
        pairs agree."""
        out = []
        for e in ("ab", "cd"):
            if e == "cd" and self.same_cd:
                return (*out, *out)
            kxy = self.kcoadd(e, x, y)
            out += [kxy, kxy if self.symmetric(e) else self.kcoadd(e, y, x)]
        return tuple(out)

    # ------------------------------------------------------------------ spectra
    def _bin(self, compact_power: np.ndarray) -> np.ndarray:
        """Binner.bin of a compact real field (the modes outside are outside every bin)."""
        return self._compact_binner.bin(compact_power)

    def cross(self, X: SplitKSet, Y: SplitKSet) -> np.ndarray:
        """Binned C^×[X, Y] of compact sets."""
        return self._bin(cross_split_power(X, Y))

    def auto(self, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
        """Binned Re[K_x K_y*]/A of compact K's."""
        return self._bin(self.work.power(kx, ky))

    def expand(self, compact: np.ndarray) -> np.ndarray:
        """A compact K on the full working grid (zero elsewhere)."""
        return self.modes.expand(compact)

    @staticmethod
    def pairs_array(kset: SplitKSet) -> np.ndarray:
        """The compact K_ij of a set, shape (n_pairs, n_modes), in sorted pair order."""
        return np.stack([kset._pairs[k] for k in sorted(kset._pairs)])

    @staticmethod
    def minus(kset: SplitKSet, arr: np.ndarray) -> SplitKSet:
        """The set K_ij − M_ij with ``arr`` from :meth:`pairs_array` (mean-field subtraction)."""
        keys = sorted(kset._pairs)
        return SplitKSet(
            kset.est, {k: kset._pairs[k] - arr[n] for n, k in enumerate(keys)}, kset.m, kset.symmetric
        )
