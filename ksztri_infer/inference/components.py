"""Model components: theory templates brought onto a measurement's L bins, one class per kind.

(docs/inference.md, "Templates".) The model is m_b = Σ_c A_c t_c(θ)_b; each component is
one template kind behind a small common interface (:class:`Component`): ``name``,
``kind``, ``amplitude`` (a parameter name, or None for A = 1), ``param_names`` (what the
template reads), ``support`` (parameter → (lo, hi)), ``convention`` (normalisation of
C^KK), ``source`` and :meth:`Component.bind`, which returns a fast function
``f(v) -> array or None`` (None = outside the support) reading the likelihood's parameter
list ``v``.

* :class:`GridComponent` (``grid``): a (z_mid, Δz[, A_z]) grid from ``ksztri templates
  ksz`` (:class:`~ksztri_infer.theory.templates.TemplateGrid`); its L bins must contain
  the measurement's bins; evaluated with the grid's own interpolator, and outside the
  grid's axes the component is out of support (checked here, so the answer does not
  depend on whether the interpolator raises or extrapolates).
* :class:`TableComponent` (``table``): a fixed C_L^KK table already on the measurement's
  bins (:func:`~ksztri_infer.inference.templates.match_table`).
* :class:`PowerLawComponent` (``power_law``): a table scaled by
  T(L; θ) = T_0(L) Π_i (θ_i / pivot_i)^{index_i}; a non-positive θ_i is out of support.
"""

from __future__ import annotations

import math

import numpy as np

from ..theory.templates import TemplateGrid
from .measurement import Measurement, normalise_convention

__all__ = ["Component", "GridComponent", "TableComponent", "PowerLawComponent"]


class Component:
    """The common interface of the template kinds (module doc)."""

    kind = ""

    def __init__(self, name: str, meas: Measurement, amplitude: str | None = None, convention=None,
                 source: str = ""):
        self.name, self.amplitude, self.source = name, amplitude, source
        self.convention = normalise_convention(convention)
        self.param_names: tuple = ()
        self.support: dict[str, tuple[float, float]] = {}
        self.n_bins = meas.n_bins

    def bind(self, index: dict):
        """Fast evaluator ``f(v)`` reading the parameters at ``index[name]`` of a list v."""
        raise NotImplementedError

    def evaluate(self, params: dict):
        """Template values (no amplitude) on the measurement bins, or None outside support."""
        names = self.param_names
        return self.bind({n: i for i, n in enumerate(names)})([float(params[n]) for n in names])


class TableComponent(Component):
    """A fixed table ``values`` on the measurement's bins (C^KK, the component's convention)."""

    kind = "table"

    def __init__(self, name: str, meas: Measurement, values, amplitude: str | None = None,
                 convention=None, source: str = ""):
        super().__init__(name, meas, amplitude=amplitude, convention=convention, source=source)
        self.t0 = np.ascontiguousarray(values, dtype=float)

    def bind(self, index: dict):
        t0 = self.t0

        def f(v):
            return t0
        return f


class PowerLawComponent(TableComponent):
    """A table scaled by Π_i (θ_i / pivot_i)^{index_i} (``pivot``, ``index``: parameter → number).

    The durations in ``pivot`` are in the analysis' duration convention
    (``history.dz_convention``; default :data:`~ksztri_infer.theory.durations.DEFAULT_DZ_CONVENTION`,
    "05-95" = AMBER's Δz_90, the convention of the AMBER-calibrated indices).
    """

    kind = "power_law"

    def __init__(self, name: str, meas: Measurement, values, pivot: dict, index: dict,
                 amplitude: str | None = None, convention=None, source: str = ""):
        super().__init__(name, meas, values, amplitude=amplitude, convention=convention, source=source)
        if not pivot or set(pivot) != set(index or {}):
            raise ValueError(f"component {name}: power_law pivot and index must name the "
                             f"same parameters, got {sorted(pivot or {})} and {sorted(index or {})}")
        self.param_names = tuple(pivot)
        self.pivot = {k: float(v) for k, v in pivot.items()}
        self.index = {k: float(index[k]) for k in self.param_names}
        for k, v in self.pivot.items():
            if not v > 0:
                raise ValueError(f"component {name}: power_law pivot {k} must be > 0, got {v}")
            self.support[k] = (0.0, math.inf)

    def bind(self, index: dict):
        t0 = self.t0
        terms = [(index[n], self.pivot[n], self.index[n]) for n in self.param_names]

        def f(v):
            fac = 1.0
            for i, p, a in terms:
                x = v[i]
                if x <= 0.0:
                    return None
                fac *= (x / p) ** a
            return t0 * fac
        return f


class GridComponent(Component):
    """A theory grid restricted to the measurement's bins; ``support`` = the grid's axes.

    ``dz_convention``: the duration convention of the grid's ``dz`` axis (from the file);
    ``grid_extra``: the file's optional node tables (``d3000_pksz``, ``tau``).
    """

    kind = "grid"

    def __init__(self, name: str, meas: Measurement, grid: TemplateGrid, amplitude: str | None = None,
                 convention=None, dz_convention: str | None = None, source: str = "",
                 grid_extra: dict | None = None):
        super().__init__(name, meas, amplitude=amplitude, convention=convention, source=source)
        self.dz_convention = dz_convention
        self.grid_extra = grid_extra or {}
        self.grid = self._restricted(grid, meas)
        self.param_names = tuple(grid.param_names)
        for nm, ax in zip(self.param_names, grid.axes, strict=True):
            ax = np.asarray(ax, dtype=float)
            self.support[nm] = (float(ax[0]), float(ax[-1]))
        if self.convention is None:
            self.convention = normalise_convention(getattr(grid, "convention", None))

    def _bin_index(self, grid: TemplateGrid, meas: Measurement) -> np.ndarray:
        """The grid bin of every measurement bin (same centres, and same edges when both say)."""
        L = np.asarray(grid.L, dtype=float)
        idx = []
        for lc in meas.L_centers:
            j = int(np.argmin(np.abs(L - lc)))
            if abs(L[j] - lc) > 1e-6 * lc:
                raise ValueError(
                    f"component {self.name}: the grid's L bins do not cover the measurement "
                    f"(no grid bin centred at L = {lc:g}; grid centres {np.round(L, 3).tolist()}); "
                    "make the grid on the measurement's L_edges")
            idx.append(j)
        idx = np.asarray(idx)
        if meas.L_edges is not None and grid.L_edges is not None:
            ge = np.asarray(grid.L_edges, dtype=float)
            lo, hi = ge[idx], ge[idx + 1]
            if not (np.allclose(lo, meas.L_edges[:-1], rtol=1e-6) and np.allclose(hi, meas.L_edges[1:],
                                                                                 rtol=1e-6)):
                raise ValueError(f"component {self.name}: the grid's L bin edges differ from the "
                                 "measurement's (same centres, other edges)")
        return idx

    def _restricted(self, grid: TemplateGrid, meas: Measurement) -> TemplateGrid:
        idx = self._bin_index(grid, meas)
        L = np.asarray(grid.L, dtype=float)
        axes = [np.asarray(a, dtype=float) for a in grid.axes]
        # the node values (the interpolator is exact at the nodes) restricted to the bins;
        # nodes the grid flags invalid stay flagged (their cells evaluate to NaN → −inf)
        vals = np.exp(np.asarray(grid._lnv)[..., idx])
        a_z = axes[2] if len(axes) == 3 else None
        extra = {}
        if hasattr(grid, "valid"):
            extra["valid"] = np.asarray(grid.valid, dtype=bool)
        if hasattr(grid, "dz_convention"):
            extra["dz_convention"] = grid.dz_convention
        return TemplateGrid(L[idx], axes[0], axes[1], vals, a_z=a_z, provenance=grid.provenance,
                            convention=grid.convention, **extra)

    def bind(self, index: dict):
        ev = self.grid.eval
        (zlo, zhi), (dlo, dhi) = self.support["z_mid"], self.support["dz"]
        iz, idz = index["z_mid"], index["dz"]
        if len(self.param_names) == 2:
            def f(v):
                z, d = v[iz], v[idz]
                if z < zlo or z > zhi or d < dlo or d > dhi:
                    return None
                out = ev(z, d)
                # NaN: a cell the grid flags unphysical (reionization ending too late)
                return None if out[0] != out[0] else out
            return f
        alo, ahi = self.support["a_z"]
        ia = index["a_z"]

        def f3(v):
            z, d, a = v[iz], v[idz], v[ia]
            if z < zlo or z > zhi or d < dlo or d > dhi or a < alo or a > ahi:
                return None
            out = ev(z, d, a)
            return None if out[0] != out[0] else out
        return f3
