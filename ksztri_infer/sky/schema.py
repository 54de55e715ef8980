"""The simulator's config: schema, the shipped default and the cross-key checks.

``load_config`` merges a user config (a YAML path or a mapping) key by key over the shipped
default (``ksztri_infer/sky/data/default_sky.yaml``), validates it against :data:`SCHEMA`
(unknown keys and bad values are reported with their dotted key) into a frozen
``SkyConfig`` (:func:`ksztri_infer.config.validate_config`, read by attribute) and runs the
checks that involve several keys (resolution vs ``lmax``, beams vs the patch, overrides,
flux ranges, injected sources, mask holes) before any work is done. The shared schema
pieces (``positive``, ``at_least``) come from :mod:`ksztri_infer.config`. See
``docs/simulator.md``.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

import numpy as np

from ..config import ConfigError, Field, as_dict, at_least, load_yaml, merge, positive, validate_config
from ..flatsky import ARCMIN
from ..instruments import get_instrument
from ..readers import InputError, load_npz

__all__ = ["SCHEMA", "default_config_path", "load_config", "read_cl_file", "geometry_kind"]


SCHEMA = {
    "seed": at_least(0, int),
    "geometry": {
        "kind": Field(str, choices=("flat", "car"), default="flat"),
        "shape": Field(list, check=lambda v: len(v) == 2 and all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 16 for n in v),
            why="must be two integers ≥ 16 (ny, nx)"),
        "res_arcmin": positive(float),
        "ra0_deg": Field(float),
        "dec0_deg": Field(float, check=lambda v: -90 < v < 90, why="must be in (−90, 90)"),
        "dec_range_deg": Field(list, nullable=True, default=None, check=lambda v: _pair(v) and (
            -90 <= v[0] < v[1] <= 90), why="must be [dec0, dec1] with −90 ≤ dec0 < dec1 ≤ 90"),
        "ra_range_deg": Field(list, nullable=True, default=None, check=lambda v: _pair(v) and (
            -360 <= min(v) and max(v) <= 720 and v[0] != v[1]),
            why="must be [ra0, ra1] in degrees (eastward from ra0 to ra1, wrapping through 0° "
                "when ra1 < ra0), ra1 ≠ ra0"),
    },
    "lmax": positive(int),
    "instrument": {
        "preset": Field(str),
        "channels": Field(list, nullable=True),
        "n_splits": positive(int, nullable=True),
        "overrides": Field(dict),
        "inhomogeneous_noise": Field(bool),
        "hit_scatter": at_least(0, float),
        "hit_ell_scale": positive(float),
    },
    "components": {
        "cmb": {
            "enabled": Field(bool), "lensed": Field(bool),
            "upsample": Field(int, check=lambda v: 1 <= v <= 4, why="must be 1 … 4"),
            "interp_order": Field(int, choices=(1, 3, 4, 5)),
            "spectra_file": Field(str, nullable=True),
        },
        "patchy_ksz": {
            "enabled": Field(bool), "d3000": at_least(0, float), "l_peak": positive(float),
            "rise": Field(float), "fall": Field(float), "cl_file": Field(str, nullable=True),
            "tautau": {
                "amplitude": at_least(0, float), "l_c": positive(float), "slope": Field(float),
                "cl_file": Field(str, nullable=True),
            },
        },
        "late_ksz": {"enabled": Field(bool), "d3000": at_least(0, float), "slope": Field(float)},
        "tsz": {
            "enabled": Field(bool), "d3000": at_least(0, float), "nu_ref_ghz": positive(float),
            "y_min_arcmin2": positive(float), "y_max_arcmin2": positive(float),
            "slope": Field(float), "y_cut_arcmin2": positive(float),
            "theta_pivot_arcmin": positive(float), "y_pivot_arcmin2": positive(float),
            "theta_slope": Field(float), "theta_scatter": at_least(0, float),
            "bin_width": Field(float, check=lambda v: 0 < v <= 1, why="must be in (0, 1]"),
        },
        "radio": {
            "enabled": Field(bool), "d3000": at_least(0, float), "nu_ref_ghz": positive(float),
            "s_cal_mjy": positive(float, nullable=True), "slope": Field(float),
            "s_min_mjy": positive(float), "s_max_mjy": positive(float),
            "s_break_mjy": positive(float, nullable=True), "slope_bright": Field(float),
            "alpha_mean": Field(float), "alpha_std": at_least(0, float),
        },
        "dusty": {
            "enabled": Field(bool), "d3000": at_least(0, float), "nu_ref_ghz": positive(float),
            "s_cal_mjy": positive(float, nullable=True), "slope": Field(float),
            "s_min_mjy": positive(float), "s_max_mjy": positive(float),
            "beta_mean": Field(float), "beta_std": at_least(0, float),
            "td_mean": positive(float), "td_lnstd": at_least(0, float),
        },
        "cib_clustered": {
            "enabled": Field(bool), "d3000": at_least(0, float), "nu_ref_ghz": positive(float),
            "index": Field(float), "beta": Field(float), "t_cib": positive(float),
        },
        "point_sources": Field(list),
    },
    "mask": {
        "apod_arcmin": at_least(0, float), "edge_arcmin": at_least(0, float),
        "holes": Field(list),
        "galactic_cut_deg": Field(float, nullable=True, default=None,
                                  check=lambda v: 0 <= v < 90, why="must be in [0, 90)"),
    },
    "output": {
        "dtype": Field(str, choices=("float32", "float64")),
        "apply_fourier_mask": Field(bool),
        "write_tau": Field(bool),
        "write_patchy_ksz": Field(bool),
        "catalog_min_mjy": at_least(0, float),
        "catalog_min_y_arcmin2": at_least(0, float),
    },
}

#: the channel fields ``instrument.overrides.<channel>`` may set, with their ranges
_OVERRIDABLE = {"freq_ghz": positive(float), "fwhm_arcmin": positive(float),
                "noise_uk_arcmin": at_least(0, float), "lknee": at_least(0, float),
                "alpha": Field(float, check=lambda v: v <= 0, why="must be ≤ 0")}
_INJECT_KEYS = {"y_arcmin", "x_arcmin", "flux_mjy", "nu_ref_ghz", "sed", "alpha", "beta",
                "t_dust"}


def _pair(v) -> bool:
    return len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def ra_width(ra_range) -> float:
    """Width (deg) of ``geometry.ra_range_deg`` = [a0, a1], eastward from a0 to a1:
    a1 − a0 when a1 > a0, else a1 − a0 + 360 (the footprint wraps through 0°; [350, 10] is
    20° wide); a span of 360° or more is the whole ring (360)."""
    a0, a1 = float(ra_range[0]), float(ra_range[1])
    w = a1 - a0 if a1 > a0 else a1 - a0 + 360.0
    return min(w, 360.0)


def default_config_path() -> Path:
    return Path(str(resources.files("ksztri_infer.sky").joinpath("data", "default_sky.yaml")))


def load_config(cfg=None):
    """Validated simulation config (a frozen ``SkyConfig``, read by attribute): from a path,
    a mapping or a ``SkyConfig`` (merged over the shipped default) or None (the default).

    Fixed keys are attributes (``cfg.components.tsz.d3000``); the free-form parts
    (``instrument.overrides``, the injected ``point_sources``) are read-only mappings, lists
    are tuples; :func:`ksztri_infer.config.as_dict` gives the plain mapping back.
    """
    default = load_yaml(default_config_path())
    if cfg is None:
        user = {}
    elif isinstance(cfg, (str, Path)):
        user = load_yaml(cfg)
    elif isinstance(cfg, dict):
        user = cfg
    elif dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        user = as_dict(cfg)
    else:
        raise ConfigError(f"config must be a path or a mapping, got {type(cfg).__name__}")
    # unknown keys must be reported, not merged silently: validate the user part first
    merged = merge(default, user)
    out = validate_config(merged, SCHEMA, "SkyConfig")
    _check_semantics(out)
    return out


def geometry_kind(cfg) -> str:
    """``geometry.kind`` of an unvalidated config (a path, mapping, ``SkyConfig`` or None);
    anything unreadable is left to :func:`load_config` to report."""
    try:
        if isinstance(cfg, (str, Path)):
            cfg = load_yaml(cfg)
        geo = cfg.get("geometry") if isinstance(cfg, Mapping) else getattr(cfg, "geometry", None)
        kind = geo.get("kind") if isinstance(geo, Mapping) else getattr(geo, "kind", None)
    except (ConfigError, AttributeError):
        return "flat"
    return kind if isinstance(kind, str) else "flat"


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def _check_semantics(cfg) -> None:
    """Cross-key checks (before any work): resolution vs lmax, beams vs patch, overrides."""
    res = cfg.geometry.res_arcmin
    nyquist = np.pi / (res * ARCMIN)
    if cfg.lmax > nyquist:
        raise ConfigError(
            f"config key lmax = {cfg.lmax} exceeds the grid Nyquist multipole "
            f"{nyquist:.0f} of geometry.res_arcmin = {res}; use finer pixels or a lower lmax")
    height, width = _extent_arcmin(cfg)
    side = min(height, width)
    _check_instrument(cfg.instrument, side)
    comp = cfg.components
    for name, c in (("radio", comp.radio), ("dusty", comp.dusty)):
        if c.s_min_mjy >= c.s_max_mjy:
            raise ConfigError(f"config key components.{name}.s_min_mjy must be < s_max_mjy")
        if c.s_cal_mjy is not None and c.s_cal_mjy <= c.s_min_mjy:
            raise ConfigError(f"config key components.{name}.s_cal_mjy must be > s_min_mjy")
    rb = comp.radio.s_break_mjy
    if rb is not None and rb <= comp.radio.s_min_mjy:
        raise ConfigError("config key components.radio.s_break_mjy must be > s_min_mjy")
    if comp.tsz.y_min_arcmin2 >= comp.tsz.y_max_arcmin2:
        raise ConfigError("config key components.tsz.y_min_arcmin2 must be < y_max_arcmin2")
    _check_injected(comp.point_sources, height, width)
    for i, h in enumerate(cfg.mask.holes):
        if not (isinstance(h, tuple) and len(h) == 3 and all(_num(v) for v in h) and h[2] > 0):
            raise ConfigError(f"config key mask.holes[{i}] must be [y_arcmin, x_arcmin, r > 0]")
    if cfg.geometry.kind != "car" and cfg.mask.galactic_cut_deg is not None:
        raise ConfigError("config key mask.galactic_cut_deg needs geometry.kind: car")
    if cfg.geometry.kind == "car" and cfg.output.apply_fourier_mask:
        raise ConfigError("config key output.apply_fourier_mask: not available for geometry.kind: "
                          "car (the analysis applies the Fourier-mode mask)")
    if cfg.mask.apod_arcmin + cfg.mask.edge_arcmin >= side / 2:
        raise ConfigError("config key mask.apod_arcmin: apodization + edge exceed half the patch")


def _extent_arcmin(cfg) -> tuple:
    """(height, width) of the map in arcmin: the flat patch, or the CAR footprint (its dec
    and RA extents; full sky without ranges). On ``car`` also checks that 180° is a whole
    number of pixels (the CAR grid of the backend)."""
    g = cfg.geometry
    if g.kind != "car":
        for key in ("dec_range_deg", "ra_range_deg"):
            if getattr(g, key) is not None:
                raise ConfigError(f"config key geometry.{key} needs geometry.kind: car")
        return g.shape[0] * g.res_arcmin, g.shape[1] * g.res_arcmin
    n = 10800.0 / g.res_arcmin
    if abs(n - round(n)) > 1e-6 * n:
        raise ConfigError(f"config key geometry.res_arcmin = {g.res_arcmin}: 180° must be a whole "
                          f"number of pixels on geometry.kind: car (10800 / res = {n:.6g})")
    if g.dec_range_deg is None and g.ra_range_deg is None and cfg.lmax > round(n) - 1:
        raise ConfigError(f"config key lmax = {cfg.lmax} exceeds {round(n) - 1}, the band-limit the "
                          f"full-sky CAR grid of geometry.res_arcmin = {g.res_arcmin} transforms exactly")
    d0, d1 = g.dec_range_deg if g.dec_range_deg is not None else (-90.0, 90.0)
    w = ra_width(g.ra_range_deg) if g.ra_range_deg is not None else 360.0
    if min(d1 - d0, w) * 60.0 < 2 * g.res_arcmin:
        key = "dec_range_deg" if d1 - d0 <= w else "ra_range_deg"
        raise ConfigError(f"config key geometry.{key}: the footprint is narrower than two pixels")
    return (d1 - d0) * 60.0, w * 60.0


def _check_instrument(inst, side: float) -> None:
    """The preset, the selected channels, the overrides and the beams vs the patch side (′)."""
    try:
        preset = get_instrument(inst.preset)
    except ValueError as exc:
        raise ConfigError(f"config key instrument.preset: {exc}") from exc
    if inst.channels is not None:
        for i, c in enumerate(inst.channels):
            if c not in preset.channel_names:
                raise ConfigError(f"config key instrument.channels[{i}]: unknown channel {c!r}; "
                                  f"{preset.name} has {preset.channel_names}")
    for ch, ov in inst.overrides.items():
        if ch not in preset.channel_names:
            raise ConfigError(f"config key instrument.overrides.{ch}: unknown channel; "
                              f"{preset.name} has {preset.channel_names}")
        if not isinstance(ov, Mapping):
            raise ConfigError(f"config key instrument.overrides.{ch} must be a mapping")
        for k, v in ov.items():
            if k not in _OVERRIDABLE:
                raise ConfigError(f"unknown config key instrument.overrides.{ch}.{k}; allowed: "
                                  f"{', '.join(sorted(_OVERRIDABLE))}")
            if not _num(v) or not _OVERRIDABLE[k].check(v):
                raise ConfigError(f"config key instrument.overrides.{ch}.{k}: invalid value {v!r}"
                                  + (" (must be ≥ 0)" if k == "noise_uk_arcmin" else ""))
    for c in preset.channels:
        fwhm = inst.overrides.get(c.name, {}).get("fwhm_arcmin", c.fwhm_arcmin)
        if fwhm >= side:
            key = (f"instrument.overrides.{c.name}.fwhm_arcmin"
                   if "fwhm_arcmin" in inst.overrides.get(c.name, {}) else "instrument.preset")
            raise ConfigError(f"config key {key}: beam FWHM {fwhm}′ of {c.name} is not smaller "
                              f"than the patch ({side}′)")


def _check_injected(sources, height: float, width: float) -> None:
    """The injected point sources (free-form mappings): keys, numbers, SED, inside the patch."""
    for i, s in enumerate(sources):
        key = f"components.point_sources[{i}]"
        if not isinstance(s, Mapping):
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
        if not (0 <= s["y_arcmin"] < height and 0 <= s["x_arcmin"] < width):
            raise ConfigError(f"config key {key}: position outside the patch")


def read_cl_file(path: str, key: str) -> np.ndarray:
    """ℓ-indexed spectrum from an npz (array ``cl`` [+ ``ell``]) or a text file (ell, cl).

    ``ell`` (default 0, 1, …) must be finite, ≥ 0 and increasing, ``cl`` finite and ≥ 0;
    linear interpolation onto every integer ℓ up to ``ell.max()``, 0 below ``ell[0]``. Every
    problem is one ConfigError naming ``key`` and the file (``docs/conventions.md``, "Bad input").
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config key {key}: file {p} does not exist")
    if p.suffix == ".npz":
        try:
            f = load_npz(p, "file", keys=("cl",))
        except InputError as exc:
            raise ConfigError(f"config key {key}: {exc}") from exc
        cl = np.asarray(f["cl"], float)
        ell = np.asarray(f["ell"], float) if "ell" in f else np.arange(cl.size)
    else:
        data = _text_table(p, key)
        if data.shape[1] < 2:
            raise ConfigError(f"config key {key}: {p} needs two columns (ell, cl)")
        ell, cl = data[:, 0], data[:, 1]
    _check_cl_table(ell, cl, p, key)
    full = np.arange(int(ell.max()) + 1)
    return np.interp(full, ell, cl, left=0.0)


def _text_table(p: Path, key: str) -> np.ndarray:
    """A whitespace-separated numeric table (at least 2D), or ConfigError naming the file."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an empty file is a warning of numpy's
            return np.loadtxt(p, ndmin=2)
    except (OSError, ValueError, UserWarning) as exc:
        reason = " ".join(str(exc).split())[:160]
        raise ConfigError(f"config key {key}: {p} is not a numeric text table ({reason})") from exc


def _check_cl_table(ell, cl, p: Path, key: str) -> None:
    if cl.ndim != 1 or cl.size == 0 or ell.shape != cl.shape:
        raise ConfigError(f"config key {key}: {p} must hold 1D arrays cl and ell of one length, got "
                          f"cl {cl.shape}, ell {ell.shape}")
    if not np.all(np.isfinite(ell)) or ell[0] < 0 or np.any(np.diff(ell) <= 0):
        raise ConfigError(f"config key {key}: {p}: ell must be finite, ≥ 0 and increasing")
    if not np.all(np.isfinite(cl)) or np.any(cl < 0):
        raise ConfigError(f"config key {key}: {p}: spectrum must be finite and ≥ 0")
