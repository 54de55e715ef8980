"""The likelihood file: YAML schema, validation and building a :class:`Likelihood`.

(docs/inference.md, "The likelihood file"; likelihoods/README.md.) Paths in the file are
relative to the file. Loaded with ``yaml.safe_load`` (:func:`ksztri_infer.config.load_yaml`)
and validated with the package's :class:`~ksztri_infer.config.Field` schema: every
problem is one :class:`~ksztri_infer.config.ConfigError` naming the key.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError, Field, load_yaml, validate
from .likelihood import CORRECTIONS, Likelihood
from .measurement import Measurement, load_measurement
from .params import ParamSpace
from .templates import (
    DEFAULT_DZ_CONVENTION,
    Component,
    header_convention,
    load_grid,
    match_table,
    read_table,
)

__all__ = ["ANALYSIS_SCHEMA", "Analysis", "load_analysis", "build_analysis", "shipped_likelihood"]


def _pos(v):
    return v > 0


def _is_int_or_mpi(v):
    return (isinstance(v, int) and not isinstance(v, bool) and v >= 1) or v == "mpi"


ANALYSIS_SCHEMA = {
    "measurement": Field(str, default=None, nullable=True,
                         doc="measurement file (.json/.npz), relative to the likelihood file"),
    "L_min": Field(float, default=None, nullable=True, doc="keep bins with centre ≥ L_min"),
    "L_max": Field(float, default=None, nullable=True, doc="keep bins with centre ≤ L_max"),
    "covariance": {
        "correction": Field(str, default="auto", choices=("auto",) + CORRECTIONS,
                            doc="auto: hartlap when n_sims is known, else none"),
        "n_sims": Field(int, default=None, nullable=True, check=_pos, why="must be > 0",
                        doc="overrides the measurement's n_sims"),
    },
    "components": Field(list, check=lambda v: len(v) >= 1, why="must list at least one component"),
    "params": Field(dict, check=lambda v: len(v) >= 1, why="must declare at least one parameter"),
    "derived": Field(dict, default={}, nullable=True),
    "constraints": Field(list, default=[], nullable=True),
    "history": {
        "z_mid": Field(str, default="z_mid"),
        "dz": Field(str, default="dz"),
        "dz_convention": Field(str, default=None, nullable=True,
                               doc="convention of the duration parameter; default: the grid's, "
                                   "else '10-90'"),
    },
    "external": {
        "tau": Field(dict, default=None, nullable=True, doc="{value, sigma}"),
        "d3000": Field(dict, default=None, nullable=True,
                       doc="{value, sigma, late: number|param, grid: FILE (default: the first "
                           "grid component)}"),
    },
    "sampler": {
        "walkers": Field(int, default=32, check=lambda v: v >= 4, why="must be ≥ 4"),
        "max_steps": Field(int, default=20000, check=_pos, why="must be > 0"),
        "seed": Field(int, default=1),
        "check_every": Field(int, default=200, check=_pos, why="must be > 0"),
        "tau_factor": Field(float, default=50.0, check=_pos, why="must be > 0",
                            doc="converged when the chain is longer than tau_factor × τ_int"),
        "pool": Field((int, str), default=1, check=_is_int_or_mpi,
                      why="must be a number of processes ≥ 1 or 'mpi'"),
        "ball": Field(float, default=1e-3, check=_pos, why="must be > 0",
                      doc="walker ball radius around the MAP, in units of each prior's width"),
        "progress": Field(bool, default=True),
    },
}

_COMPONENT_SCHEMA = {
    "name": Field(str, check=lambda v: v.isidentifier(), why="must be an identifier"),
    "template": Field(dict),
    "amplitude": Field(str, default=None, nullable=True),
}

_TEMPLATE_SCHEMA = {
    "grid": Field(str, default=None, nullable=True),
    "table": Field(str, default=None, nullable=True),
    "column": Field(str, default=None, nullable=True, doc="table column with C^KK"),
    "component": Field(str, default="clkk_reion", doc="array of a grid file"),
    "convention": Field(str, default=None, nullable=True, doc="normalisation convention"),
    "scaling": Field(dict, default=None, nullable=True),
}

_EXT_SCHEMA = {
    "tau": {"value": Field(float), "sigma": Field(float, check=_pos, why="must be > 0")},
    "d3000": {"value": Field(float), "sigma": Field(float, check=_pos, why="must be > 0"),
              "late": Field((float, str), default=0.0), "grid": Field(str, default=None, nullable=True)},
}


@dataclass
class Analysis:
    """A validated likelihood file: config, measurement, likelihood and a fingerprint."""

    path: Path | None
    config: dict
    measurement: Measurement
    likelihood: Likelihood
    fingerprint: str
    dz_convention: str | None
    convention: str | None

    @property
    def sampler(self) -> dict:
        return self.config["sampler"]


def _resolve(base: Path | None, p: str) -> Path:
    q = Path(p).expanduser()
    return q if q.is_absolute() or base is None else (base / q)


def _file_digest(h, path: Path):
    h.update(str(path.name).encode())
    h.update(path.read_bytes())


def shipped_likelihood(name) -> Path:
    """``name`` if it is a file, else the shipped likelihood file of that name (if any)."""
    p = Path(name)
    if p.is_file() or p.parent != Path("."):
        return p
    here = Path(__file__).resolve().parents[2] / "likelihoods"
    cands = [here / p.name, here / f"{p.name}.yaml"]
    try:
        from importlib.resources import files

        root = Path(str(files("ksztri_infer.likelihoods")))
        cands += [root / p.name, root / f"{p.name}.yaml"]
    except (ModuleNotFoundError, TypeError):
        pass
    return next((c for c in cands if c.is_file()), p)


def load_analysis(path, measurement=None, overrides: dict | None = None) -> Analysis:
    """Read and validate a likelihood file; ``measurement`` replaces its measurement path.

    A name that is not a file is looked up among the shipped ``likelihoods/`` (with or
    without ``.yaml``), so the installed package finds e.g. ``example_power_law``."""
    path = shipped_likelihood(path)
    raw = load_yaml(path)
    if overrides:
        from ..config import merge

        raw = merge(raw, overrides)
    return build_analysis(raw, base=path.resolve().parent, measurement=measurement, path=path)


def build_analysis(raw: dict, base: Path | None = None, measurement=None,
                   path: Path | None = None) -> Analysis:
    """Build an :class:`Analysis` from a likelihood-file mapping (see module doc)."""
    cfg = validate(raw, ANALYSIS_SCHEMA)
    # the fingerprint covers what defines the posterior (not the sampler's run settings, so
    # a rerun with a larger step cap continues the chain), plus every input file's bytes
    ident = {k: v for k, v in cfg.items() if k != "sampler"}
    h = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode())
    if measurement is not None:
        mpath = Path(measurement)
    elif cfg["measurement"] is not None:
        mpath = _resolve(base, cfg["measurement"])
    else:
        raise ConfigError("missing required config key measurement (or give --measurement)")
    meas = load_measurement(mpath, cfg["L_min"], cfg["L_max"])
    _file_digest(h, mpath)
    comps, dz_convs, grid_extra = [], [], None
    names = set()
    for i, craw in enumerate(cfg["components"]):
        c = validate(craw, _COMPONENT_SCHEMA, prefix=f"components[{i}].")
        if c["name"] in names:
            raise ConfigError(f"components[{i}].name {c['name']!r} is used twice")
        names.add(c["name"])
        t = validate(c["template"], _TEMPLATE_SCHEMA, prefix=f"components[{i}].template.")
        what = f"components[{i}] ({c['name']})"
        if (t["grid"] is None) == (t["table"] is None):
            raise ConfigError(f"{what}.template needs exactly one of grid, table")
        if t["grid"] is not None:
            if t["scaling"] is not None:
                raise ConfigError(f"{what}.template: scaling applies to tables, not grids")
            gpath = _resolve(base, t["grid"])
            grid, dzc, extra = load_grid(gpath, component=t["component"])
            _file_digest(h, gpath)
            comp = Component(c["name"], "grid", meas, amplitude=c["amplitude"], grid=grid,
                             convention=t["convention"] or grid.convention, dz_convention=dzc,
                             source=str(gpath), grid_extra=extra)
            dz_convs.append(dzc)
            if grid_extra is None and "d3000_pksz" in extra:
                grid_extra = (grid, extra)
        else:
            tpath = _resolve(base, t["table"])
            L, vals, header = read_table(tpath, column=t["column"])
            _file_digest(h, tpath)
            values = match_table(L, vals, meas, f"{what} table {tpath}")
            conv = t["convention"] or header_convention(header)
            if t["scaling"] is None:
                comp = Component(c["name"], "table", meas, amplitude=c["amplitude"], values=values,
                                 convention=conv, source=str(tpath))
            else:
                sc = t["scaling"]
                if set(sc) != {"power_law"} or not isinstance(sc["power_law"], dict):
                    raise ConfigError(f"{what}.template.scaling must be {{power_law: {{pivot: ..., "
                                      f"index: ...}}}}, got {sc!r}")
                pl = sc["power_law"]
                unknown = sorted(set(pl) - {"pivot", "index"})
                if unknown or not isinstance(pl.get("pivot"), dict) or not isinstance(pl.get("index"), dict):
                    raise ConfigError(f"{what}.template.scaling.power_law needs mappings pivot and index")
                comp = Component(c["name"], "power_law", meas, amplitude=c["amplitude"], values=values,
                                 pivot=pl["pivot"], index=pl["index"], convention=conv,
                                 source=str(tpath))
        if meas.convention is not None and comp.convention is not None and comp.convention != meas.convention:
            raise ValueError(f"{what}: template normalisation convention {comp.convention!r} differs "
                             f"from the measurement's {meas.convention!r}; convert one of them")
        comps.append(comp)
    space = ParamSpace(cfg["params"], cfg["derived"] or {}, cfg["constraints"] or [])
    # history and duration convention
    if len(set(dz_convs)) > 1:
        raise ValueError(f"grid components use different duration conventions {sorted(set(dz_convs))}")
    hcfg = cfg["history"]
    dz_conv = hcfg["dz_convention"] or (dz_convs[0] if dz_convs else None)
    if dz_convs and hcfg["dz_convention"] and hcfg["dz_convention"] != dz_convs[0]:
        raise ValueError(f"history.dz_convention {hcfg['dz_convention']!r} differs from the grid's "
                         f"dz_convention {dz_convs[0]!r}")
    vnames = set(space.names) | set(space.derived)
    history = None
    if hcfg["z_mid"] in vnames and hcfg["dz"] in vnames:
        try:
            from ..theory.reionization import TanhHistory

            TanhHistory(z_mid=10.0, dz=1.0).duration(dz_conv or DEFAULT_DZ_CONVENTION)
        except ValueError as exc:
            raise ConfigError(f"history.dz_convention: {exc}") from None
        history = (hcfg["z_mid"], hcfg["dz"], dz_conv or DEFAULT_DZ_CONVENTION)
    # external Gaussian terms
    external = {}
    ecfg = cfg["external"]
    if ecfg["tau"] is not None:
        external["tau"] = validate(ecfg["tau"], _EXT_SCHEMA["tau"], prefix="external.tau.")
    if ecfg["d3000"] is not None:
        d = validate(ecfg["d3000"], _EXT_SCHEMA["d3000"], prefix="external.d3000.")
        if d["grid"] is not None:
            gpath = _resolve(base, d["grid"])
            g, _, extra = load_grid(gpath)
            _file_digest(h, gpath)
            grid_extra = (g, extra)
        if grid_extra is None or "d3000_pksz" not in grid_extra[1]:
            raise ConfigError("external.d3000 needs a theory grid with a d3000_pksz table "
                              "(a grid component, or external.d3000.grid)")
        g, extra = grid_extra
        from ..theory.templates import TemplateGrid

        tab = extra["d3000_pksz"]
        if tab.ndim != 2:
            raise ConfigError("external.d3000: grids with an a_z axis are not supported for D_3000")
        d["table"] = TemplateGrid([1.0], g.axes[0], g.axes[1], tab[..., None])
        external["d3000"] = d
    if (external and history is None):
        raise ConfigError(f"external {sorted(external)} needs parameters {hcfg['z_mid']!r} and "
                          f"{hcfg['dz']!r} (see history)")
    # support: narrow the prior box by the grid axes, then check the constraints
    lo_box, hi_box = space.box()
    for comp in comps:
        for nm, (a, b) in comp.support.items():
            if nm in space.free:
                i = space.free.index(nm)
                lo_box[i], hi_box[i] = max(lo_box[i], a), min(hi_box[i], b)
            elif nm in space.fixed and not (a <= space.fixed[nm] <= b):
                raise ValueError(f"fixed {nm} = {space.fixed[nm]:g} is outside component "
                                 f"{comp.name}'s range [{a:g}, {b:g}]")
    corr = cfg["covariance"]["correction"]
    n_sims = cfg["covariance"]["n_sims"] if cfg["covariance"]["n_sims"] is not None else meas.n_sims
    if corr == "auto":
        corr = "hartlap" if n_sims is not None else "none"
    lik = Likelihood(meas, comps, space, correction=corr, n_sims=n_sims, external=external,
                     history=history)
    lik.feasible_point = space.check_feasible(lo_box, hi_box)
    lik.support_box = (lo_box, hi_box)
    return Analysis(path=path, config=cfg, measurement=meas, likelihood=lik,
                    fingerprint=h.hexdigest()[:16], dz_convention=history[2] if history else dz_conv,
                    convention=meas.convention or next((c.convention for c in comps if c.convention), None))


def measurement_summary(meas: Measurement) -> dict:
    """Plain-JSON view of a measurement (for run metadata)."""
    return {"L_centers": meas.L_centers.tolist(), "clkk": meas.clkk.tolist(),
            "err": meas.err.tolist(), "cov": np.asarray(meas.cov).tolist(),
            "L_edges": None if meas.L_edges is None else meas.L_edges.tolist(),
            "n_sims": meas.n_sims, "convention": meas.convention, "source": meas.source}
