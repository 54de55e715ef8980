"""The simulator's config: schema, the shipped default and the cross-key checks.

``load_config`` merges a user config (a YAML path or a mapping) key by key over the shipped
default (``ksztri_infer/sky/data/default_sky.yaml``), validates it against :data:`SCHEMA`
(unknown keys and bad values are reported with their dotted key) and runs the checks
that involve several keys (resolution vs ``lmax``, beams vs the patch, overrides, flux
ranges, injected sources, mask holes) before any work is done. See ``docs/simulator.md``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from ..config import ConfigError, Field, load_yaml, merge, validate
from ..flatsky import ARCMIN
from ..instruments import get_instrument

__all__ = ["SCHEMA", "default_config_path", "load_config", "read_cl_file"]


def _pos(v):
    return v > 0


def _nonneg(v):
    return v >= 0


def _F(kind=float, check=None, why="invalid value", **kw):
    return Field(kind, check=check, why=why, **kw)


POS = dict(check=_pos, why="must be > 0")
NONNEG = dict(check=_nonneg, why="must be ≥ 0")

SCHEMA = {
    "seed": _F(int, **NONNEG),
    "geometry": {
        "shape": _F(list, check=lambda v: len(v) == 2 and all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 16 for n in v),
            why="must be two integers ≥ 16 (ny, nx)"),
        "res_arcmin": _F(float, **POS),
        "ra0_deg": _F(float),
        "dec0_deg": _F(float, check=lambda v: -90 < v < 90, why="must be in (−90, 90)"),
    },
    "lmax": _F(int, **POS),
    "instrument": {
        "preset": _F(str),
        "channels": _F(list, nullable=True),
        "n_splits": _F(int, nullable=True, **POS),
        "overrides": _F(dict),
        "inhomogeneous_noise": _F(bool),
        "hit_scatter": _F(float, **NONNEG),
        "hit_ell_scale": _F(float, **POS),
    },
    "components": {
        "cmb": {
            "enabled": _F(bool), "lensed": _F(bool),
            "upsample": _F(int, check=lambda v: 1 <= v <= 4, why="must be 1 … 4"),
            "interp_order": _F(int, choices=(1, 3, 4, 5)),
            "spectra_file": _F(str, nullable=True),
        },
        "patchy_ksz": {
            "enabled": _F(bool), "d3000": _F(float, **NONNEG), "l_peak": _F(float, **POS),
            "rise": _F(float), "fall": _F(float), "cl_file": _F(str, nullable=True),
            "tautau": {
                "amplitude": _F(float, **NONNEG), "l_c": _F(float, **POS), "slope": _F(float),
                "cl_file": _F(str, nullable=True),
            },
        },
        "late_ksz": {"enabled": _F(bool), "d3000": _F(float, **NONNEG), "slope": _F(float)},
        "tsz": {
            "enabled": _F(bool), "d3000": _F(float, **NONNEG), "nu_ref_ghz": _F(float, **POS),
            "y_min_arcmin2": _F(float, **POS), "y_max_arcmin2": _F(float, **POS),
            "slope": _F(float), "y_cut_arcmin2": _F(float, **POS),
            "theta_pivot_arcmin": _F(float, **POS), "y_pivot_arcmin2": _F(float, **POS),
            "theta_slope": _F(float), "theta_scatter": _F(float, **NONNEG),
            "bin_width": _F(float, check=lambda v: 0 < v <= 1, why="must be in (0, 1]"),
        },
        "radio": {
            "enabled": _F(bool), "d3000": _F(float, **NONNEG), "nu_ref_ghz": _F(float, **POS),
            "s_cal_mjy": _F(float, nullable=True, **POS), "slope": _F(float),
            "s_min_mjy": _F(float, **POS), "s_max_mjy": _F(float, **POS),
            "s_break_mjy": _F(float, nullable=True, **POS), "slope_bright": _F(float),
            "alpha_mean": _F(float), "alpha_std": _F(float, **NONNEG),
        },
        "dusty": {
            "enabled": _F(bool), "d3000": _F(float, **NONNEG), "nu_ref_ghz": _F(float, **POS),
            "s_cal_mjy": _F(float, nullable=True, **POS), "slope": _F(float),
            "s_min_mjy": _F(float, **POS), "s_max_mjy": _F(float, **POS),
            "beta_mean": _F(float), "beta_std": _F(float, **NONNEG),
            "td_mean": _F(float, **POS), "td_lnstd": _F(float, **NONNEG),
        },
        "cib_clustered": {
            "enabled": _F(bool), "d3000": _F(float, **NONNEG), "nu_ref_ghz": _F(float, **POS),
            "index": _F(float), "beta": _F(float), "t_cib": _F(float, **POS),
        },
        "point_sources": _F(list),
    },
    "mask": {
        "apod_arcmin": _F(float, **NONNEG), "edge_arcmin": _F(float, **NONNEG),
        "holes": _F(list),
    },
    "output": {
        "dtype": _F(str, choices=("float32", "float64")),
        "apply_fourier_mask": _F(bool),
        "write_tau": _F(bool),
        "write_patchy_ksz": _F(bool),
        "catalog_min_mjy": _F(float, **NONNEG),
        "catalog_min_y_arcmin2": _F(float, **NONNEG),
    },
}

_OVERRIDABLE = {"freq_ghz": _pos, "fwhm_arcmin": _pos, "noise_uk_arcmin": _nonneg,
                "lknee": _nonneg, "alpha": lambda v: v <= 0}
_INJECT_KEYS = {"y_arcmin", "x_arcmin", "flux_mjy", "nu_ref_ghz", "sed", "alpha", "beta",
                "t_dust"}


def default_config_path() -> Path:
    return Path(str(resources.files("ksztri_infer.sky").joinpath("data", "default_sky.yaml")))


def load_config(cfg=None) -> dict:
    """Validated simulation config: a path, a dict (merged over the default) or None."""
    default = load_yaml(default_config_path())
    if cfg is None:
        user = {}
    elif isinstance(cfg, (str, Path)):
        user = load_yaml(cfg)
    elif isinstance(cfg, dict):
        user = cfg
    else:
        raise ConfigError(f"config must be a path or a mapping, got {type(cfg).__name__}")
    # unknown keys must be reported, not merged silently: validate the user part first
    merged = merge(default, user)
    out = validate(merged, SCHEMA)
    _check_semantics(out)
    return out


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def _check_semantics(cfg: dict) -> None:
    """Cross-key checks (before any work): resolution vs lmax, beams vs patch, overrides."""
    g = cfg["geometry"]
    ny, nx = g["shape"]
    res = g["res_arcmin"]
    nyquist = np.pi / (res * ARCMIN)
    if cfg["lmax"] > nyquist:
        raise ConfigError(
            f"config key lmax = {cfg['lmax']} exceeds the grid Nyquist multipole "
            f"{nyquist:.0f} of geometry.res_arcmin = {res}; use finer pixels or a lower lmax")
    inst = cfg["instrument"]
    try:
        preset = get_instrument(inst["preset"])
    except ValueError as exc:
        raise ConfigError(f"config key instrument.preset: {exc}") from exc
    if inst["channels"] is not None:
        for i, c in enumerate(inst["channels"]):
            if c not in preset.channel_names:
                raise ConfigError(f"config key instrument.channels[{i}]: unknown channel {c!r}; "
                                  f"{preset.name} has {preset.channel_names}")
    for ch, ov in inst["overrides"].items():
        if ch not in preset.channel_names:
            raise ConfigError(f"config key instrument.overrides.{ch}: unknown channel; "
                              f"{preset.name} has {preset.channel_names}")
        if not isinstance(ov, dict):
            raise ConfigError(f"config key instrument.overrides.{ch} must be a mapping")
        for k, v in ov.items():
            if k not in _OVERRIDABLE:
                raise ConfigError(f"unknown config key instrument.overrides.{ch}.{k}; allowed: "
                                  f"{', '.join(sorted(_OVERRIDABLE))}")
            if not _num(v) or not _OVERRIDABLE[k](v):
                raise ConfigError(f"config key instrument.overrides.{ch}.{k}: invalid value {v!r}"
                                  + (" (must be ≥ 0)" if k == "noise_uk_arcmin" else ""))
    side = min(ny, nx) * res
    for c in preset.channels:
        fwhm = inst["overrides"].get(c.name, {}).get("fwhm_arcmin", c.fwhm_arcmin)
        if fwhm >= side:
            key = (f"instrument.overrides.{c.name}.fwhm_arcmin"
                   if "fwhm_arcmin" in inst["overrides"].get(c.name, {}) else "instrument.preset")
            raise ConfigError(f"config key {key}: beam FWHM {fwhm}′ of {c.name} is not smaller "
                              f"than the patch ({side}′)")
    comp = cfg["components"]
    for name in ("radio", "dusty"):
        c = comp[name]
        if c["s_min_mjy"] >= c["s_max_mjy"]:
            raise ConfigError(f"config key components.{name}.s_min_mjy must be < s_max_mjy")
        if c["s_cal_mjy"] is not None and c["s_cal_mjy"] <= c["s_min_mjy"]:
            raise ConfigError(f"config key components.{name}.s_cal_mjy must be > s_min_mjy")
    rb = comp["radio"]["s_break_mjy"]
    if rb is not None and rb <= comp["radio"]["s_min_mjy"]:
        raise ConfigError("config key components.radio.s_break_mjy must be > s_min_mjy")
    if comp["tsz"]["y_min_arcmin2"] >= comp["tsz"]["y_max_arcmin2"]:
        raise ConfigError("config key components.tsz.y_min_arcmin2 must be < y_max_arcmin2")
    for i, s in enumerate(comp["point_sources"]):
        key = f"components.point_sources[{i}]"
        if not isinstance(s, dict):
            raise ConfigError(f"config key {key} must be a mapping")
        bad = set(s) - _INJECT_KEYS
        if bad:
            raise ConfigError(f"unknown config key {key}.{sorted(bad)[0]}; allowed: "
                              f"{', '.join(sorted(_INJECT_KEYS))}")
        for k in ("y_arcmin", "x_arcmin", "flux_mjy", "nu_ref_ghz"):
            if k not in s or not _num(s[k]):
                raise ConfigError(f"config key {key}.{k} is required (a number)")
        if s.get("sed", "radio") not in ("radio", "dusty"):
            raise ConfigError(f"config key {key}.sed must be 'radio' or 'dusty'")
        if not (0 <= s["y_arcmin"] < ny * res and 0 <= s["x_arcmin"] < nx * res):
            raise ConfigError(f"config key {key}: position outside the patch")
    for i, h in enumerate(cfg["mask"]["holes"]):
        if not (isinstance(h, list) and len(h) == 3 and all(_num(v) for v in h) and h[2] > 0):
            raise ConfigError(f"config key mask.holes[{i}] must be [y_arcmin, x_arcmin, r > 0]")
    if cfg["mask"]["apod_arcmin"] + cfg["mask"]["edge_arcmin"] >= side / 2:
        raise ConfigError("config key mask.apod_arcmin: apodization + edge exceed half the patch")


def read_cl_file(path: str, key: str) -> np.ndarray:
    """ℓ-indexed spectrum from an npz (array ``cl`` [+ ``ell``]) or a text file (ell, cl)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config key {key}: file {p} does not exist")
    if p.suffix == ".npz":
        with np.load(p, allow_pickle=False) as f:
            if "cl" not in f.files:
                raise ConfigError(f"config key {key}: {p} has no array 'cl'")
            cl = np.asarray(f["cl"], float)
            ell = np.asarray(f["ell"], float) if "ell" in f.files else np.arange(cl.size)
    else:
        data = np.loadtxt(p, ndmin=2)
        if data.shape[1] < 2:
            raise ConfigError(f"config key {key}: {p} needs two columns (ell, cl)")
        ell, cl = data[:, 0], data[:, 1]
    if not np.all(np.isfinite(cl)) or np.any(cl < 0):
        raise ConfigError(f"config key {key}: spectrum must be finite and ≥ 0")
    full = np.arange(int(ell.max()) + 1)
    return np.interp(full, ell, cl, left=0.0)
