"""Model components: theory templates brought onto a measurement's L bins.

Three kinds (docs/inference.md, "Templates"):

* ``grid``: a (z_mid, Δz[, A_z]) grid from ``ksztri templates ksz`` (:class:`TemplateGrid`);
  its L bins must contain the measurement's bins; evaluated with the grid's own
  interpolator, and −inf log-likelihood outside the grid's axes (checked here, so the
  answer does not depend on whether the interpolator raises or extrapolates).
* ``table``: a fixed C_L^KK table (CSV or whitespace text with ``#`` header lines, or NPZ),
  taken bin by bin when its L values are the measurement's bin centres, else averaged over
  the bins (mode-weighted, when the measurement has bin edges) or interpolated at the
  centres.
* a table with a ``power_law`` scaling: T(L; θ) = T_0(L) Π_i (θ_i / pivot_i)^{index_i}.

Each component is *bound* to the likelihood's parameter vector: :meth:`Component.bind`
returns a fast function ``f(v) -> array or None`` (None = outside the support).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from ..theory.templates import Template1D, TemplateGrid, load_template
from .measurement import Measurement, normalise_convention

__all__ = ["Component", "read_table", "load_grid", "match_table", "header_convention",
           "DEFAULT_DZ_CONVENTION"]

#: duration convention of a grid's ``dz`` axis when the file does not say (today's grids)
DEFAULT_DZ_CONVENTION = "10-90"


def header_convention(header: str):
    """A normalisation ``convention`` named in a table's ``#`` header (JSON or ``key: value``)."""
    try:
        meta = json.loads(header)
    except (json.JSONDecodeError, TypeError):
        meta = None
    if isinstance(meta, dict):
        if "convention" in meta:
            return str(meta["convention"])
        cfg = meta.get("config")
        if isinstance(cfg, dict) and "convention" in cfg:
            return str(cfg["convention"])
        return None
    m = re.search(r"^\s*convention\s*[:=]\s*['\"]?([\w\-]+)", header or "", flags=re.M)
    return m.group(1) if m else None


def read_table(path, column: str | None = None):
    """Read a C^KK table: returns ``(L, values, header_text)``.

    Text (.txt/.dat/.csv, comma or whitespace separated): ``#`` lines are the header; an
    optional first row of column names (then the L column is ``L`` or ``L_center`` and the
    value column ``column`` or the first of ``clkk_reion``, ``clkk``, ``clkk_total``);
    without names the first two columns are L and C^KK. NPZ: arrays ``L`` and ``clkk``.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"template table {path} does not exist")
    if path.suffix == ".npz":
        t = load_template(path, column=column)
        if isinstance(t, TemplateGrid):
            raise ValueError(f"{path} is a (z_mid, dz) grid: use template: {{grid: {path.name}}}")
        return np.asarray(t.L), np.asarray(t.values), t.provenance
    lines = path.read_text().splitlines()
    header = "\n".join(ln.lstrip()[1:].strip() for ln in lines if ln.lstrip().startswith("#"))
    body = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not body:
        raise ValueError(f"template table {path} has no data rows")

    def split(ln):
        return [t for t in re.split(r"[,\s]+", ln.strip()) if t]

    first = split(body[0])
    try:
        [float(t) for t in first]
        names = None
        rows = body
    except ValueError:
        names = first
        rows = body[1:]
    try:
        data = np.array([[float(t) for t in split(r)] for r in rows], dtype=float)
    except ValueError as exc:
        raise ValueError(f"template table {path}: non-numeric data ({exc})") from None
    if data.ndim != 2 or data.shape[0] < 1 or data.shape[1] < 2:
        raise ValueError(f"template table {path}: need at least two columns (L, C^KK) and one row")
    if names is None:
        if column is not None:
            raise ValueError(f"template table {path} has no column names, so column {column!r} "
                             "cannot be chosen")
        return data[:, 0], data[:, 1], header
    if len(names) != data.shape[1]:
        raise ValueError(f"template table {path}: {len(names)} column names but {data.shape[1]} columns")
    cols = dict(zip(names, data.T, strict=True))
    lcol = next((c for c in ("L", "L_center", "ell", "l") if c in cols), names[0])
    if column is not None:
        if column not in cols:
            raise ValueError(f"template table {path} has no column {column!r}; columns: {names}")
        vcol = column
    else:
        vcol = next((c for c in ("clkk_reion", "clkk", "clkk_total", "ClKK", "C_L") if c in cols),
                    names[1])
    return cols[lcol], cols[vcol], header


def match_table(L, values, meas: Measurement, what: str) -> np.ndarray:
    """The table's values on the measurement's bins (module doc); ValueError if not covered."""
    L = np.asarray(L, dtype=float)
    values = np.asarray(values, dtype=float)
    if L.ndim != 1 or L.shape != values.shape or L.size < 1:
        raise ValueError(f"{what}: L and C^KK columns must be 1D of equal length")
    if np.any(~np.isfinite(values)) or np.any(~np.isfinite(L)):
        raise ValueError(f"{what}: the table has non-finite values")
    order = np.argsort(L)
    L, values = L[order], values[order]
    if L.size > 1 and np.any(np.diff(L) <= 0):
        raise ValueError(f"{what}: repeated L values in the table")
    c = meas.L_centers
    idx = np.searchsorted(L, c)
    hit = np.zeros(c.size, dtype=bool)
    for k, (i, lc) in enumerate(zip(idx, c, strict=True)):
        for j in (i - 1, i):
            if 0 <= j < L.size and abs(L[j] - lc) <= 1e-6 * lc:
                hit[k] = True
                idx[k] = j
    if np.all(hit):
        return values[idx].copy()
    need_lo, need_hi = (meas.L_edges[0], meas.L_edges[-1]) if meas.L_edges is not None else (c[0], c[-1])
    tol = 1e-9
    if L.size < 2 or L[0] > need_lo * (1 + tol) or L[-1] < need_hi * (1 - tol):
        raise ValueError(f"{what}: the template's L bins do not cover the measurement (template L "
                         f"{L[0]:g}..{L[-1]:g}, measurement needs {need_lo:g}..{need_hi:g})")
    t = Template1D(np.clip(L, 1e-12, None), values)
    if meas.L_edges is not None:
        return t.rebin(meas.L_edges).values
    return t.at(c)


def load_grid(path, component: str = "clkk_reion"):
    """A :class:`TemplateGrid` plus the file's ``dz_convention`` (default '10-90') and the
    optional ``d3000_pksz`` and ``tau`` node tables."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"template grid {path} does not exist")
    g = TemplateGrid.from_npz(path, component=component)
    extra = {}
    with np.load(path, allow_pickle=False) as d:
        dzc = str(d["dz_convention"]) if "dz_convention" in d.files else None
        dzc = dzc or getattr(g, "dz_convention", None) or DEFAULT_DZ_CONVENTION
        for k in ("d3000_pksz", "tau"):
            if k in d.files:
                extra[k] = np.asarray(d[k], dtype=float)
    return g, dzc, extra


class Component:
    """One model component: ``amplitude`` (parameter name or None = 1) × template.

    ``kind`` is 'grid', 'table' or 'power_law'. ``param_names`` are the parameters the
    template reads; ``support`` maps a parameter to its (lo, hi) (grid axes).
    """

    def __init__(self, name: str, kind: str, meas: Measurement, amplitude: str | None = None,
                 values=None, grid: TemplateGrid | None = None, pivot: dict | None = None,
                 index: dict | None = None, convention=None, dz_convention=None, source: str = "",
                 grid_extra: dict | None = None):
        self.name, self.kind, self.amplitude = name, kind, amplitude
        self.source = source
        self.convention = normalise_convention(convention)
        self.dz_convention = dz_convention
        self.grid_extra = grid_extra or {}
        self.support: dict[str, tuple[float, float]] = {}
        self.n_bins = meas.n_bins
        if kind == "grid":
            self._grid_from(grid, meas)
        elif kind in ("table", "power_law"):
            self.t0 = np.ascontiguousarray(values, dtype=float)
            self.param_names = ()
            if kind == "power_law":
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
        else:  # pragma: no cover - analysis validates kinds
            raise ValueError(f"unknown component kind {kind!r}")

    def _grid_from(self, grid: TemplateGrid, meas: Measurement):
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
        self.grid = TemplateGrid(L[idx], axes[0], axes[1], vals, a_z=a_z, provenance=grid.provenance,
                                 convention=grid.convention, **extra)
        self.param_names = tuple(grid.param_names)
        for nm, ax in zip(self.param_names, axes, strict=True):
            self.support[nm] = (float(ax[0]), float(ax[-1]))
        if self.convention is None:
            self.convention = normalise_convention(getattr(grid, "convention", None))

    # ---- evaluation ---------------------------------------------------------------------
    def evaluate(self, params: dict):
        """Template values (no amplitude) on the measurement bins, or None outside support."""
        names = self.param_names
        return self.bind({n: i for i, n in enumerate(names)})([float(params[n]) for n in names])

    def bind(self, index: dict):
        """Fast evaluator ``f(v)`` reading the parameters at ``index[name]`` of a list v."""
        if self.kind == "table":
            t0 = self.t0

            def f(v):
                return t0
            return f
        if self.kind == "power_law":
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
        g = self.grid
        ev = g.eval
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
