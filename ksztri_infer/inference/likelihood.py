"""The C_L^KK likelihood: Gaussian with the Hartlap factor, or Sellentin–Heavens; pure numpy.

(docs/inference.md, "Likelihood".) With r = d − Σ_c A_c t_c(θ) and χ² = rᵀ C⁻¹ r:

* ``hartlap``: ln L = −½ h χ², h = (N − n_bins − 2)/(N − 1) for N simulations;
* ``sellentin_heavens``: ln L = −(N/2) ln(1 + χ²/(N − 1)) (the covariance's uncertainty
  marginalised; no Hartlap factor);
* ``none``: ln L = −½ χ².

Constants are dropped. Optional Gaussian terms: a measured kSZ power D_3000 (patchy part
from a theory grid's ``d3000_pksz`` table plus a late-time part) and the optical depth τ.
The call path (:meth:`Likelihood.logpost`) works on Python floats and small contiguous
arrays: a grid template costs one interpolator call, the χ² one 8×8 product.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..theory.templates import TemplateGrid
from .measurement import Measurement
from .params import ParamSpace, TanhBuiltins

__all__ = ["Likelihood", "hartlap_factor", "CORRECTIONS", "History", "TauTerm", "D3000Term"]

CORRECTIONS = ("hartlap", "sellentin_heavens", "none")


class History(NamedTuple):
    """The parameters of the tanh history: midpoint and duration names, the duration's
    convention ('05-95', ...; docs/inference.md, "Parameters")."""

    z_mid: str
    dz: str
    dz_convention: str


@dataclass(frozen=True)
class TauTerm:
    """Gaussian term on the optical depth: value ± sigma (dimensionless)."""

    value: float
    sigma: float


@dataclass(frozen=True)
class D3000Term:
    """Gaussian term on the kSZ power D_3000 = patchy + late [μK²]: value ± sigma; ``late`` a
    number or a parameter name; ``table`` a one-bin :class:`TemplateGrid` of the patchy part."""

    value: float
    sigma: float
    late: float | str
    table: TemplateGrid


def hartlap_factor(n_sims: int, n_bins: int) -> float:
    """(N − n_bins − 2)/(N − 1); ValueError unless N > n_bins + 2."""
    if n_sims is None:
        raise ValueError("the Hartlap factor needs n_sims (the number of simulations behind the "
                         "covariance): set it in the measurement file or covariance.n_sims")
    if n_sims <= n_bins + 2:
        raise ValueError(f"n_sims = {n_sims} must exceed n_bins + 2 = {n_bins + 2} for the Hartlap "
                         "factor (the inverse covariance is not usable)")
    return (n_sims - n_bins - 2.0) / (n_sims - 1.0)


def _bin(meas: Measurement, a) -> str:
    """'bin b (L = …)' of the largest (or first non-finite) |a_b|."""
    a = np.abs(np.asarray(a, dtype=float))
    bad = ~np.isfinite(a)
    b = int(np.argmax(bad)) if np.any(bad) else int(np.argmax(a))
    return f"bin {b} (L = {meas.L_centers[b]:g})"


def _check_scale(whiten, data, meas: Measurement) -> None:
    """ValueError naming the measurement and the bin when the inverse covariance or the χ² of
    the data overflows double precision (e.g. clkk = 1e300: a units mistake)."""
    src = f"measurement {meas.source}" if meas.source else "measurement"
    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(whiten)):
            raise ValueError(f"{src}: cov cannot be inverted in double precision (its inverse overflows; "
                             f"smallest variance {np.min(np.diag(meas.cov)):.3g}): check its units")
        y = whiten @ data
        chi2 = float(y @ y)
        if not (np.all(np.isfinite(y)) and math.isfinite(chi2)):
            z = data / meas.err
            raise ValueError(f"{src}: clkk in {_bin(meas, z)} is {float(np.max(np.abs(z))):.3g} σ from zero: "
                             "the χ² overflows double precision (check the units of clkk and cov)")


class Likelihood:
    """ln posterior of the free parameters ``space.free`` (module doc).

    ``components``: :class:`~ksztri_infer.inference.components.Component` list. ``external``:
    optional ``{"tau": TauTerm, "d3000": D3000Term}``. ``history``: a :class:`History` or None.
    """

    def __init__(self, meas: Measurement, components: list, space: ParamSpace,
                 correction: str = "hartlap", n_sims: int | None = None, external: dict | None = None,
                 history: History | None = None):
        if correction not in CORRECTIONS:
            raise ValueError(f"covariance.correction must be one of {list(CORRECTIONS)}, got {correction!r}")
        self.meas, self.components, self.space = meas, list(components), space
        self.correction = correction
        n = meas.n_bins
        self.n_sims = meas.n_sims if n_sims is None else int(n_sims)
        Lc = np.linalg.cholesky(meas.cov)
        self.whiten = np.ascontiguousarray(np.linalg.inv(Lc))  # C⁻¹ = Wᵀ W
        cinv_raw = self.whiten.T @ self.whiten
        self.hartlap = 1.0
        if correction == "hartlap":
            self.hartlap = hartlap_factor(self.n_sims, n)
        elif correction == "sellentin_heavens":
            if self.n_sims is None:
                raise ValueError("covariance.correction sellentin_heavens needs n_sims (in the "
                                 "measurement file or covariance.n_sims)")
            if self.n_sims <= n:
                raise ValueError(f"n_sims = {self.n_sims} must exceed n_bins = {n} for the "
                                 "Sellentin–Heavens likelihood")
        self.cinv = self.hartlap * cinv_raw  # the inverse covariance the Gaussian χ² uses
        self.data = np.ascontiguousarray(meas.clkk)
        _check_scale(self.whiten, self.data, meas)
        # names of the parameter list v: base parameters, then affine derived ones
        self.vnames = list(space.names) + list(space.derived)
        self.index = {nm: i for i, nm in enumerate(self.vnames)}
        self._check_names(external, history)
        self._base = [space.fixed.get(nm, math.nan) for nm in space.names]
        self._free_pos = [space.names.index(nm) for nm in space.free]
        self._derived = [([(space.names.index(k), c) for k, c in coeffs.items()], off)
                         for coeffs, off in space.derived.values()]
        self._priors = []
        for i, nm in enumerate(space.free):
            p = space.priors[nm]
            self._priors.append((i, p.kind, p.a, p.b))
        vi = self.index
        self._constraints = [([(vi[k], c) for k, c in coeffs.items()], lo, hi)
                             for coeffs, lo, hi, _ in space.constraints]
        self._comps = [(c.bind(vi), None if c.amplitude is None else vi[c.amplitude])
                       for c in self.components]
        self.history = history
        self.builtins = None
        if history is not None:
            zn, dn, conv = history
            lo, hi = self._range_of(zn), self._range_of(dn)
            self.builtins = TanhBuiltins(conv, z_range=lo, dz_range=hi)
        self.external = external or {}
        self._ext = self._bind_external(self.external)
        # set by the analysis: the prior box narrowed to the templates' ranges, and an
        # interior point of the constraints (start of the optimiser)
        self.support_box = space.box()
        self.feasible_point = None

    # ---- set-up ------------------------------------------------------------------------
    def _range_of(self, name):
        """Finite range of a base or derived parameter over the prior box (for tables)."""
        blo, bhi = self.space.box()
        if name in self.space.fixed:
            v = self.space.fixed[name]
            return (v, v + 1e-3)
        if name in self.space.free:
            i = self.space.free.index(name)
            return (float(blo[i]), float(bhi[i]))
        coeffs, off = self.space.derived[name]
        lo = hi = off
        for k, c in coeffs.items():
            if k in self.space.fixed:
                lo += c * self.space.fixed[k]
                hi += c * self.space.fixed[k]
            else:
                i = self.space.free.index(k)
                a, b = c * blo[i], c * bhi[i]
                lo, hi = lo + min(a, b), hi + max(a, b)
        return (float(lo), float(hi))

    def _check_names(self, external, history):
        known = set(self.vnames)
        used = set()
        for c in self.components:
            for nm in list(c.param_names) + ([c.amplitude] if c.amplitude else []):
                if nm not in known:
                    raise ValueError(f"component {c.name} needs parameter {nm!r}: declare it in params "
                                     "(or as a derived parameter)")
                used.add(nm)
        ext = external or {}
        if "d3000" in ext and isinstance(ext["d3000"].late, str):
            nm = ext["d3000"].late
            if nm not in known:
                raise ValueError(f"external.d3000.late names unknown parameter {nm!r}")
            used.add(nm)
        if history is not None and ({"tau", "d3000"} & set(ext)):
            used |= {history[0], history[1]}
        # every base parameter must be read by something
        used_base = set()
        for nm in used:
            if nm in self.space.derived:
                used_base |= set(self.space.derived[nm][0])
            else:
                used_base.add(nm)
        used_base |= self.space.referenced()
        unused = [nm for nm in self.space.names if nm not in used_base]
        if unused:
            raise ValueError(f"prior on unknown parameter {unused[0]!r}: no component, derived "
                             "parameter, constraint or external term uses it")

    def _bind_external(self, ext):
        out = []
        if "tau" in ext:
            if self.builtins is None:
                raise ValueError("external.tau needs a reionization history: parameters named z_mid and "
                                 "dz (or history: {z_mid: NAME, dz: NAME})")
            t: TauTerm = ext["tau"]
            iz, idz = self.index[self.history[0]], self.index[self.history[1]]
            tf = self.builtins.tau_fast
            mu, sig = float(t.value), float(t.sigma)

            def tau_term(v, iz=iz, idz=idz, mu=mu, sig=sig):
                x = tf(v[iz], v[idz])
                if x != x:
                    return -math.inf
                u = (x - mu) / sig
                return -0.5 * u * u
            out.append(tau_term)
        if "d3000" in ext:
            t: D3000Term = ext["d3000"]
            if self.history is None:
                raise ValueError("external.d3000 needs parameters z_mid and dz")
            tab = t.table
            (zlo, zhi), (dlo, dhi) = (float(tab.axes[0][0]), float(tab.axes[0][-1])), (
                float(tab.axes[1][0]), float(tab.axes[1][-1]))
            iz, idz = self.index[self.history[0]], self.index[self.history[1]]
            late = t.late
            il = self.index[late] if isinstance(late, str) else None
            late = 0.0 if il is not None else float(late)
            mu, sig = float(t.value), float(t.sigma)
            ev = tab.eval

            def d3000_term(v, iz=iz, idz=idz, mu=mu, sig=sig):
                z, d = v[iz], v[idz]
                if z < zlo or z > zhi or d < dlo or d > dhi:
                    return -math.inf
                D = ev(z, d)[0] + (v[il] if il is not None else late)
                u = (D - mu) / sig
                return -0.5 * u * u
            out.append(d3000_term)
        return out

    # ---- evaluation --------------------------------------------------------------------
    def values(self, x) -> list:
        """The parameter list v (base parameters then affine derived) for free vector x."""
        v = list(self._base)
        xs = x.tolist() if hasattr(x, "tolist") else list(x)
        for j, xi in zip(self._free_pos, xs, strict=True):
            v[j] = xi
        for terms, off in self._derived:
            s = off
            for k, c in terms:
                s += c * v[k]
            v.append(s)
        return v

    def logprior_v(self, v) -> float:
        lp = 0.0
        fp = self._free_pos
        for i, kind, a, b in self._priors:
            x = v[fp[i]]
            if kind == "uniform":
                if x < a or x > b:
                    return -math.inf
            elif kind == "gauss":
                u = (x - a) / b
                lp -= 0.5 * u * u
            else:  # loguniform
                if x < a or x > b:
                    return -math.inf
                lp -= math.log(x)
        for terms, lo, hi in self._constraints:
            s = 0.0
            for k, c in terms:
                s += c * v[k]
            if s < lo or s > hi:
                return -math.inf
        return lp

    def in_support_v(self, v) -> bool:
        """Inside the linear constraints (the prior densities aside)."""
        for terms, lo, hi in self._constraints:
            s = 0.0
            for k, c in terms:
                s += c * v[k]
            if s < lo or s > hi:
                return False
        return True

    def model_v(self, v):
        """Total model on the bins for parameter list v, or None outside a template's support."""
        m = None
        for f, ia in self._comps:
            t = f(v)
            if t is None:
                return None
            if ia is not None:
                t = v[ia] * t
            m = t if m is None else m + t
        return m

    def chi2_of_model(self, m) -> float:
        """rᵀ C⁻¹ r without the Hartlap factor."""
        y = self.whiten @ (self.data - m)
        return float(y @ y)

    def loglike_v(self, v) -> float:
        m = self.model_v(v)
        if m is None:
            return -math.inf
        y = self.whiten @ (self.data - m)
        chi2 = float(y @ y)
        if self.correction == "sellentin_heavens":
            N = self.n_sims
            ll = -0.5 * N * math.log1p(chi2 / (N - 1.0))
        else:
            ll = -0.5 * self.hartlap * chi2
        for term in self._ext:
            ll += term(v)
        return ll

    def loglike(self, x) -> float:
        """ln L of the free vector x (no prior; −inf outside template supports)."""
        return self.loglike_v(self.values(x))

    def logprior(self, x) -> float:
        return self.logprior_v(self.values(x))

    def logpost(self, x) -> float:
        """ln prior + ln L (up to a constant); −inf outside the support."""
        v = self.values(x)
        lp = self.logprior_v(v)
        if lp == -math.inf:
            return lp
        return lp + self.loglike_v(v)

    __call__ = logpost

    # ---- helpers for fits, reports and plots -------------------------------------------
    def component_values(self, x) -> dict:
        """Each component's A_c t_c on the bins at free vector x (NaN outside support)."""
        v = self.values(x)
        out = {}
        for c, (f, ia) in zip(self.components, self._comps, strict=True):
            t = f(v)
            if t is None:
                out[c.name] = np.full(self.meas.n_bins, np.nan)
            else:
                out[c.name] = np.array(t * (1.0 if ia is None else v[ia]), dtype=float)
        return out

    def templates_at(self, x) -> dict:
        """Each component's template t_c (without amplitude) at free vector x."""
        v = self.values(x)
        out = {}
        for c, (f, _) in zip(self.components, self._comps, strict=True):
            t = f(v)
            out[c.name] = None if t is None else np.array(t, dtype=float)
        return out

    def chi2(self, x) -> float:
        m = self.model_v(self.values(x))
        return math.inf if m is None else self.chi2_of_model(m)

    def explain(self, x) -> str:
        """Why ln posterior(x) is not finite, naming the parameter, constraint, component,
        bin or external term at fault (for the error of a start point without posterior)."""
        v = self.values(x)
        for nm, xi in zip(self.space.free, [v[j] for j in self._free_pos], strict=True):
            p = self.space.priors[nm]
            if not (p.lower <= xi <= p.upper) or not math.isfinite(xi):
                return f"{nm} = {xi:g} is outside its prior {p.describe()}"
        for (terms, lo, hi), (*_, text) in zip(self._constraints, self.space.constraints, strict=True):
            s = sum(c * v[k] for k, c in terms)
            if s < lo or s > hi:
                return f"the constraint {text} is not satisfied"
        with np.errstate(all="ignore"):
            return self._explain_model(v)

    def _explain_model(self, v) -> str:
        m = None
        for c, (f, ia) in zip(self.components, self._comps, strict=True):
            t = f(v)
            if t is None:
                rng = ", ".join(f"{k} in [{a:g}, {b:g}]" for k, (a, b) in c.support.items())
                return f"component {c.name} is outside its template's range ({rng})"
            t = np.asarray(t if ia is None else v[ia] * t, dtype=float)
            if not np.all(np.isfinite(t)):
                return f"component {c.name} ({c.source or c.kind}) is not finite in {_bin(self.meas, t)}"
            m = t if m is None else m + t
        r = self.data - m
        y = self.whiten @ r
        if not (np.all(np.isfinite(y)) and math.isfinite(float(y @ y))):
            return (f"the χ² overflows: the data − model difference in {_bin(self.meas, r / self.meas.err)} "
                    "is too large for the covariance (check the units of the templates, clkk and cov)")
        names = [n for n in ("tau", "d3000") if n in self.external]
        for nm, term in zip(names, self._ext, strict=True):
            val = term(v)
            if not math.isfinite(val):
                return f"the external.{nm} term is not finite there (the history or the D_3000 grid's range)"
        return "the log-likelihood is not finite"

    def derived_table(self, samples: np.ndarray) -> dict:
        """Affine derived and built-in history parameters for free samples (n, n_free)."""
        samples = np.atleast_2d(samples)
        base = self.space.base_vector(samples)
        out = self.space.derived_values(base)
        if self.history is not None:
            zn, dn, _ = self.history

            def col(nm):
                if nm in out:
                    return out[nm]
                return base[:, self.space.names.index(nm)]
            out.update(self.builtins.all(col(zn), col(dn)))
        return out

    @property
    def free(self) -> list:
        return list(self.space.free)
