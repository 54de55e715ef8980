"""The foreground-template YAML schema (``ksztri templates foreground --config``).

Every key has a default (``docs/foregrounds.md``, "Configuration"): simulated skies
(``data`` unset; or one written sky's folders), the default sky of the simulator, the
paper's source and cluster thresholds, the measurement's baseline filter (ℓ 3000–4000,
its L bins and Fourier mask) and the two baseline estimators (MV in every leg; one leg
tSZ+CIB-nulled), each plain and lensing-hardened.
"""

from __future__ import annotations

import numpy as np

from ..config import ConfigError, Field, validate
from ..measure.config import HARDENING

__all__ = ["FOREGROUND_SCHEMA", "DEFAULT_ESTIMATORS", "validate_foreground_config"]

DEFAULT_ESTIMATORS = [
    {"name": "mv", "legs": ["mv", "mv", "mv", "mv"], "hardening": "none"},
    {"name": "one_leg_nulled", "legs": ["mv", "tsz_cib_nulled", "mv", "mv"], "hardening": "none"},
    {"name": "mv_lh", "legs": ["mv", "mv", "mv", "mv"], "hardening": "lensing"},
    {"name": "one_leg_nulled_lh", "legs": ["mv", "tsz_cib_nulled", "mv", "mv"],
     "hardening": "lensing"},
]


def _edges_ok(v):
    return (isinstance(v, list) and len(v) >= 2 and v[0] > 0
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            and all(b > a for a, b in zip(v, v[1:])))


def _estimators_ok(v):
    if not isinstance(v, list) or not v:
        return False
    names = set()
    for e in v:
        if not isinstance(e, dict) or set(e) - {"name", "legs", "hardening"}:
            return False
        legs = e.get("legs")
        if not (isinstance(e.get("name"), str) and e["name"] and isinstance(legs, list)
                and len(legs) == 4 and all(isinstance(x, str) and x for x in legs)
                and e.get("hardening", "none") in HARDENING):
            return False
        names.add(e["name"])
    return len(names) == len(v)


FOREGROUND_SCHEMA = {
    "sky": Field(dict, default={}, doc="simulator config merged over the default sky"),
    "data": {
        "sky": Field(str, default=None, nullable=True,
                     doc="a ksztri simulate folder: the template of that one sky (with sources, ilc)"),
        "sources": Field(str, default=None, nullable=True, doc="the ksztri sources run on it"),
        "ilc": Field(str, default=None, nullable=True, doc="the ksztri ilc run on that"),
    },
    "seed": Field(int, default=0, check=lambda v: v >= 0, why="must be ≥ 0"),
    "n_sims": Field(int, default=8, check=lambda v: v >= 3, why="must be ≥ 3 (leave-one-out mean field)"),
    "subtract": Field(bool, default=True, doc="source and cluster finding on the full sky"),
    "sources": Field(dict, default={}, doc="ksztri sources config (holes must stay off)"),
    "detect_in_mask": Field(bool, default=False,
                            doc="detections only where the mask ≥ sources.filter.mask_min"),
    "ilc": Field(dict, default={}, doc="ksztri ilc config (variants are set by the legs)"),
    "lmin": Field(int, default=3000, check=lambda v: v >= 2, why="must be ≥ 2"),
    "lmax": Field(int, default=4000, check=lambda v: v >= 3, why="must be ≥ 3"),
    "L_edges": Field(list, default=[float(x) for x in np.linspace(5.0, 300.0, 9)], check=_edges_ok,
                     why="must be an increasing list of positive multipoles"),
    "band": Field(float, default=500.0, check=lambda v: v >= 0, why="must be ≥ 0"),
    "fourier_mask": {
        "enabled": Field(bool, default=True),
        "lx": Field(float, default=90.0, check=lambda v: v >= 0, why="must be ≥ 0"),
        "ly": Field(float, default=50.0, check=lambda v: v >= 0, why="must be ≥ 0"),
    },
    "filter": {
        "pksz": Field(str, default="fiducial", choices=("fiducial", "flat")),
        "cl_tot_file": Field(str, default=None, nullable=True,
                             doc="npz with cl_tot_<variant> (a measurement's ilc_spectra.npz); "
                                 "null = the mean full-sky ILC power of the realisations"),
    },
    "estimators": Field(list, default=DEFAULT_ESTIMATORS, check=_estimators_ok,
                        why="must be a list of {name, legs: [A, B, C, D], hardening} with unique names"),
    "mean_field": Field(str, default="gaussian", choices=("gaussian", "sims"),
                        doc="per-sky Gaussian draws with its own power, or leave-one-out means"),
    "n_mf": Field(int, default=4, check=lambda v: v >= 2, why="must be ≥ 2"),
    "n0_form": Field(str, default="own", choices=("own", "rd_linear"),
                     doc="N0 of each sky from its own power, or the RDN0-like linear form"),
    "smooth_2d_pixels": Field(float, default=2.0, check=lambda v: v >= 0, why="must be ≥ 0"),
    "poisson": {
        "enabled": Field(bool, default=True),
        "s_cut_mjy": Field(float, default=None, nullable=True, check=lambda v: v > 0,
                           why="must be > 0", doc="flux cut at each population's ν_ref; null: none"),
    },
}


#: keys that describe the simulated skies, which a written sky (``data``) fixes itself
DATA_FIXES = ("sky", "seed", "n_sims", "subtract", "sources", "detect_in_mask", "ilc")


def validate_foreground_config(cfg: dict | None) -> dict:
    """Validated config with defaults; ConfigError naming the key on bad input."""
    out = validate(cfg, FOREGROUND_SCHEMA)
    d = out["data"]
    given = [k for k in ("sky", "sources", "ilc") if d[k] is not None]
    if given and len(given) < 3:
        missing = [k for k in ("sky", "sources", "ilc") if d[k] is None]
        raise ConfigError(f"config key data.{missing[0]}: data needs sky, sources and ilc folders")
    if given:
        clash = [k for k in DATA_FIXES if k in (cfg or {})]
        if clash:
            raise ConfigError(f"config key {clash[0]}: not used with data (the written sky fixes its "
                              "simulator config, seed, source subtraction and ILC)")
        if out["mean_field"] != "gaussian":
            raise ConfigError("config key mean_field: a single written sky (data) needs the per-sky "
                              "gaussian mean field")
    if out["lmin"] >= out["lmax"]:
        raise ConfigError(f"config key lmin ({out['lmin']}) must be < lmax ({out['lmax']})")
    for e in out["estimators"]:
        e.setdefault("hardening", "none")
    if out["sources"].get("holes", {}).get("enabled", False):
        raise ConfigError("config key sources.holes.enabled: inpainting is not linear; "
                          "the foreground residual needs subtraction only")
    return out
