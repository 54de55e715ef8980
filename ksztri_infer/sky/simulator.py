"""The multi-frequency sky simulator behind ``ksztri simulate``.

Sky model (all maps in μK_CMB, band centres, Gaussian beams):

    T_ν^{split k} = B_ν * [ CMB_lensed + kSZ_patchy + kSZ_late
                            + T_CMB f_tSZ(ν) y + f_CIB(ν) CIB_clustered
                            + radio_ν + dusty_ν + injected_ν ] + noise_{ν,k}

* every component is drawn on the periodic grid of the patch and band-limited to
  |l| ≤ ``lmax``; noise is white to the pixel scale;
* splits: independent noise per split for ground-based channels (each split has the
  coadd level × sqrt(n_splits)); one map repeated in every split for Planck channels
  (``shared_splits``); the sky is common to all splits;
* the Fourier-mode mask of the preset is *not* applied to the maps by default (the data
  maps are delivered unfiltered; the analysis applies it): ``output.apply_fourier_mask``;
* maps are not multiplied by the mask; ``mask.fits`` holds the apodized analysis mask.

Outputs: ``maps/{channel}_split{k}.fits`` (CAR WCS, BUNIT uK_CMB), ``mask.fits``,
``hits.fits`` (relative hit counts, when inhomogeneous noise is on), ``truth.json``
(config, seed, streams, geometry, channels, component amplitudes, source numbers, injected
spectra sampled every 20 multipoles and measured component spectra),
``truth_spectra.npz`` (the injected ℓ-indexed spectra at full resolution),
``tau.fits`` (the τ field modulating the patchy kSZ, ``output.write_tau``),
``patchy_ksz.fits`` (unbeamed patchy kSZ, ``output.write_patchy_ksz``),
``catalog.npz`` (positions, fluxes per channel and SED parameters of the sources above
``output.catalog_min_mjy``, and the clusters above ``output.catalog_min_y_arcmin2``) and, with
``preview``, ``preview_maps.png`` and ``preview_spectra.png``. Every file is written
atomically (temporary file + rename), so an interrupted run leaves no partial file.

Randomness: ``random.stream(seed, *names)`` per component / channel / split.
"""

from __future__ import annotations

import copy
import json
import shutil
import time
from dataclasses import asdict
from importlib import resources
from pathlib import Path

import numpy as np

from ..config import ConfigError, Field, load_yaml, merge, validate
from ..flatsky import (
    ARCMIN,
    Binner,
    FlatSkyGeometry,
    atomic_path,
    fourier_mask,
    gaussian_beam,
    patch_mask,
    spectrum_to_grid,
    write_map,
)
from ..instruments import get_instrument
from ..seds import T_CMB, cib_sed_cmb, mbb_flux_ratio, radio_flux_ratio, tsz_sed
from . import cmb as cmb_mod
from .ksz import cltautau_model, d_to_cl, late_ksz_spectrum, patchy_ksz, pksz_spectrum
from .noise import hit_map, noise_map
from .random import gaussian_harm, stream
from .sources import DustyPopulation, RadioPopulation, paint_point_sources
from .tsz import ClusterPopulation, paint_y

__all__ = ["SCHEMA", "default_config_path", "load_config", "SkySimulator", "simulate"]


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


def _read_cl_file(path: str, key: str) -> np.ndarray:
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


class SkySimulator:
    """Builds every model from a validated config; ``run`` draws and writes one sky."""

    def __init__(self, cfg: dict | None = None):
        self.cfg = load_config(cfg)
        c = self.cfg
        g = c["geometry"]
        self.geometry = FlatSkyGeometry(tuple(g["shape"]), g["res_arcmin"])
        self.lmax = int(c["lmax"])
        inst = get_instrument(c["instrument"]["preset"])
        if c["instrument"]["channels"] is not None:
            inst = inst.select(c["instrument"]["channels"])
        inst = inst.with_overrides(c["instrument"]["overrides"])
        self.instrument = inst
        self.n_splits = int(c["instrument"]["n_splits"] or inst.n_splits)
        comp = c["components"]
        ell = np.arange(self.lmax + 1)
        self.ell = ell
        # --- models (fail here, before any work)
        try:
            self.spectra = cmb_mod.cmb_spectra(comp["cmb"]["spectra_file"])
        except (OSError, ValueError) as exc:
            raise ConfigError(f"config key components.cmb.spectra_file: {exc}") from exc
        pk = comp["patchy_ksz"]
        if pk["cl_file"]:
            raw = _read_cl_file(pk["cl_file"], "components.patchy_ksz.cl_file")
            raw = np.pad(raw, (0, max(0, self.lmax + 1 - raw.size)))[: self.lmax + 1]
            d = raw[3000] * 3000 * 3001 / (2 * np.pi) if raw.size > 3000 else 0
            if d <= 0:
                raise ConfigError("config key components.patchy_ksz.cl_file: C_3000 must be > 0")
            self.cl_pksz = raw * pk["d3000"] / d
        else:
            self.cl_pksz = pksz_spectrum(self.lmax, pk["d3000"], pk["l_peak"], pk["rise"],
                                         pk["fall"])
        tt = pk["tautau"]
        if tt["cl_file"]:
            raw = _read_cl_file(tt["cl_file"], "components.patchy_ksz.tautau.cl_file")
            self.cl_tautau = np.pad(raw, (0, max(0, self.lmax + 1 - raw.size)))[: self.lmax + 1]
        else:
            self.cl_tautau = cltautau_model(self.lmax, tt["amplitude"], tt["l_c"], tt["slope"])
        lk = comp["late_ksz"]
        self.cl_late = late_ksz_spectrum(self.lmax, lk["d3000"], lk["slope"])
        ts = comp["tsz"]
        self.clusters = ClusterPopulation.from_d3000(
            ts["d3000"], ts["nu_ref_ghz"], y_min=ts["y_min_arcmin2"], y_max=ts["y_max_arcmin2"],
            slope=ts["slope"], y_cut=ts["y_cut_arcmin2"], theta_pivot=ts["theta_pivot_arcmin"],
            y_pivot=ts["y_pivot_arcmin2"], theta_slope=ts["theta_slope"],
            theta_scatter=ts["theta_scatter"])
        r = comp["radio"]
        self.radio = RadioPopulation.from_d3000(
            r["d3000"], r["nu_ref_ghz"], r["slope"], r["s_min_mjy"] * 1e-3, r["s_max_mjy"] * 1e-3,
            None if r["s_cal_mjy"] is None else r["s_cal_mjy"] * 1e-3,
            s_break=None if r["s_break_mjy"] is None else r["s_break_mjy"] * 1e-3,
            slope_bright=r["slope_bright"], alpha_mean=r["alpha_mean"], alpha_std=r["alpha_std"])
        d = comp["dusty"]
        self.dusty = DustyPopulation.from_d3000(
            d["d3000"], d["nu_ref_ghz"], d["slope"], d["s_min_mjy"] * 1e-3, d["s_max_mjy"] * 1e-3,
            None if d["s_cal_mjy"] is None else d["s_cal_mjy"] * 1e-3,
            beta_mean=d["beta_mean"], beta_std=d["beta_std"], td_mean=d["td_mean"],
            td_lnstd=d["td_lnstd"])
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if comp[name]["enabled"] and pop.mean_number(self.geometry.area) > 3e7:
                raise ConfigError(f"config key components.{name}.s_min_mjy: "
                                  f"{pop.mean_number(self.geometry.area):.3g} sources expected")
        cc = comp["cib_clustered"]
        cl = np.zeros(self.lmax + 1)
        cl[1:] = (ell[1:] / 3000.0) ** cc["index"]
        self.cl_cib = cl * d_to_cl(np.array([3000.0]), np.array([cc["d3000"]]))[0]

    # ------------------------------------------------------------------ helpers
    def cl_y_ell(self) -> np.ndarray:
        """Expected Poisson C_ℓ^yy of the cluster population, ℓ-indexed (cached)."""
        if getattr(self, "_cl_y", None) is None:
            l_s = np.unique(np.concatenate([np.geomspace(1, self.lmax, 400), [self.lmax]]))
            cl = np.interp(self.ell, l_s, self.clusters.cl_y(l_s))
            cl[0] = 0.0
            self._cl_y = cl
        return self._cl_y

    def enabled(self, name: str) -> bool:
        return bool(self.cfg["components"][name]["enabled"])

    def beam(self, channel) -> np.ndarray:
        return gaussian_beam(channel.fwhm_arcmin, self.lmax)

    def seed(self, seed=None) -> int:
        return int(self.cfg["seed"] if seed is None else seed)

    def expected_spectra(self, channel) -> dict:
        """Injected (unbeamed) sky spectra at ``channel`` (μK², ℓ-indexed) and split noise."""
        nu = channel.freq_ghz
        out = {}
        if self.enabled("cmb"):
            key = "tt_lensed" if self.cfg["components"]["cmb"]["lensed"] else "tt_unlensed"
            cl = np.zeros(self.lmax + 1)
            src = self.spectra[key][: self.lmax + 1]
            cl[: src.size] = src
            out["cmb"] = cl
        if self.enabled("patchy_ksz"):
            out["patchy_ksz"] = self.cl_pksz.copy()
        if self.enabled("late_ksz"):
            out["late_ksz"] = self.cl_late.copy()
        if self.enabled("tsz"):
            out["tsz"] = self.cl_y_ell() * (T_CMB * 1e6 * float(tsz_sed(nu))) ** 2
        if self.enabled("cib_clustered"):
            cc = self.cfg["components"]["cib_clustered"]
            out["cib_clustered"] = self.cl_cib * cib_sed_cmb(
                nu, cc["nu_ref_ghz"], cc["beta"], cc["t_cib"]) ** 2
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if self.enabled(name):
                cl = np.full(self.lmax + 1, pop.cl_uk(nu))
                cl[0] = 0.0
                out[name] = cl
        out["noise_split"] = channel.noise_spectrum(self.lmax, self.n_splits, per_split=True)
        return out

    # ---------------------------------------------------------------- drawing
    def draw_common(self, seed: int, keep_aux: bool = False) -> dict:
        """Frequency-independent fields and catalogues of one sky (harmonic, unbeamed).

        Returns a dict with ``bb`` (blackbody sum: CMB + kSZ, μK·sr), ``y`` (Compton y·sr),
        ``cib`` (clustered CIB at its reference frequency), catalogues ``radio``,
        ``dusty``, ``clusters``, per-component harmonic fields under ``parts`` when
        ``keep_aux`` and bookkeeping under ``info``.
        """
        g = self.geometry
        band = g.lmap <= self.lmax
        comp = self.cfg["components"]
        out = {"parts": {}, "info": {}}
        bb = np.zeros(g.hshape, complex)
        if self.enabled("cmb"):
            c = comp["cmb"]
            h = cmb_mod.lensed_cmb(g, stream(seed, "cmb", "unlensed"), stream(seed, "cmb", "phi"),
                                   self.spectra, lensed=c["lensed"], upsample=c["upsample"],
                                   order=c["interp_order"])
            h *= band
            bb += h
            if keep_aux:
                out["parts"]["cmb"] = h
        if self.enabled("patchy_ksz"):
            h, tau_h, clipped = patchy_ksz(g, self.cl_pksz, self.cl_tautau,
                                           stream(seed, "patchy_ksz", "g"),
                                           stream(seed, "patchy_ksz", "tau"))
            h *= band
            bb += h
            out["info"]["patchy_ksz_clipped_fraction"] = clipped
            out["tau"] = tau_h
            if keep_aux:
                out["parts"]["patchy_ksz"] = h
        if self.enabled("late_ksz"):
            h = gaussian_harm(g, self.cl_late, stream(seed, "late_ksz"), "late_ksz")
            bb += h
            if keep_aux:
                out["parts"]["late_ksz"] = h
        out["bb"] = bb
        if self.enabled("tsz"):
            cat = self.clusters.draw(g, stream(seed, "tsz"))
            out["clusters"] = cat
            out["y"] = paint_y(g, cat, comp["tsz"]["bin_width"]) * band
            out["info"]["n_clusters"] = len(cat)
        if self.enabled("cib_clustered"):
            out["cib"] = gaussian_harm(g, self.cl_cib, stream(seed, "cib_clustered"), "cib")
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if self.enabled(name):
                out[name] = pop.draw(g, stream(seed, name))
                out["info"][f"n_{name}"] = len(out[name])
        return out

    def injected_fluxes(self, nu_ghz: float):
        """Pixel indices and fluxes (Jy) at ``nu_ghz`` of the configured injected sources."""
        g = self.geometry
        ry, rx = np.broadcast_to(np.asarray(g.res_arcmin, float), (2,))
        pix, flux = [], []
        for s in self.cfg["components"]["point_sources"]:
            iy, ix = int(s["y_arcmin"] / ry), int(s["x_arcmin"] / rx)
            pix.append(iy * g.shape[1] + ix)
            if s.get("sed", "radio") == "radio":
                ratio = radio_flux_ratio(nu_ghz, s["nu_ref_ghz"], s.get("alpha", -0.5))
            else:
                ratio = mbb_flux_ratio(nu_ghz, s["nu_ref_ghz"], s.get("beta", 1.5),
                                       s.get("t_dust", 24.0))
            flux.append(s["flux_mjy"] * 1e-3 * float(ratio))
        return np.array(pix, dtype=np.int64), np.array(flux, dtype=float)

    def channel_sky(self, common: dict, channel, parts: dict | None = None) -> np.ndarray:
        """Unbeamed harmonic sky at ``channel`` (μK·sr); per-component fields into ``parts``."""
        g = self.geometry
        nu = channel.freq_ghz
        comp = self.cfg["components"]
        band = g.lmap <= self.lmax
        sky = common["bb"].copy()
        if "y" in common:
            h = common["y"] * (T_CMB * 1e6 * float(tsz_sed(nu)))
            sky += h
            if parts is not None:
                parts["tsz"] = h
        if "cib" in common:
            cc = comp["cib_clustered"]
            h = common["cib"] * float(cib_sed_cmb(nu, cc["nu_ref_ghz"], cc["beta"], cc["t_cib"]))
            sky += h
            if parts is not None:
                parts["cib_clustered"] = h
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if name in common:
                cat = common[name]
                h = paint_point_sources(g, cat.pix, pop.flux(cat, nu), nu) * band
                sky += h
                if parts is not None:
                    parts[name] = h
        if comp["point_sources"]:
            pix, flux = self.injected_fluxes(nu)
            sky += paint_point_sources(g, pix, flux, nu) * band
        return sky

    def beamed_map(self, sky_harm: np.ndarray, channel) -> np.ndarray:
        g = self.geometry
        b2d = spectrum_to_grid(self.beam(channel), g.lmap)
        return g.harm2map(sky_harm * b2d)

    def noise(self, seed: int, channel, split: int, hits=None) -> np.ndarray:
        """Noise map of one split (shared-split channels: the same map for every split)."""
        k = 0 if channel.shared_splits else int(split)
        nl = channel.noise_spectrum(self.lmax, self.n_splits, per_split=True)
        h = hits if channel.inhomogeneous and hits is not None else None
        return noise_map(self.geometry, nl, stream(seed, "noise", channel.name, k), hits=h)

    def hits(self, seed: int):
        inst = self.cfg["instrument"]
        if not inst["inhomogeneous_noise"] or not any(c.inhomogeneous
                                                      for c in self.instrument.channels):
            return None
        return hit_map(self.geometry, stream(seed, "hits"), inst["hit_scatter"],
                       inst["hit_ell_scale"])

    def mask(self) -> np.ndarray:
        m = self.cfg["mask"]
        return patch_mask(self.geometry, m["apod_arcmin"], m["edge_arcmin"],
                          [tuple(h) for h in m["holes"]])

    # -------------------------------------------------------------------- run
    def run(self, out_dir, seed: int | None = None, preview: bool = False,
            progress: bool = False) -> dict:
        """Draw one sky and write it under ``out_dir``; returns the truth dict."""
        t0 = time.time()
        seed = self.seed(seed)
        if isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        out_dir = Path(out_dir)
        maps_dir = out_dir / "maps"
        maps_dir.mkdir(parents=True, exist_ok=True)
        g = self.geometry
        wcs = g.make_wcs(self.cfg["geometry"]["ra0_deg"], self.cfg["geometry"]["dec0_deg"])
        dtype = np.dtype(self.cfg["output"]["dtype"])
        fmask = None
        if self.cfg["output"]["apply_fourier_mask"] and self.instrument.fourier_mask:
            fmask = fourier_mask(g, *self.instrument.fourier_mask)
        edges = np.unique(np.concatenate([np.arange(0, 2000, 100), np.arange(2000, 10001, 250)]))
        edges = edges[(edges >= 2 * max(g.fundamental)) & (edges <= min(self.lmax, g.nyquist))]
        binner = Binner(g, edges)
        bar = _progress(progress, total=len(self.instrument.channels) * self.n_splits + 2)

        common = self.draw_common(seed, keep_aux=True)
        measured = {"ell_centers": binner.mode_centers.tolist(), "bb": {}, "channels": {}}
        parts = common.pop("parts")
        for name, h in parts.items():
            measured["bb"][name] = binner.spectrum(h).tolist()
        if self.cfg["output"]["write_patchy_ksz"] and "patchy_ksz" in parts:
            common["parts_kept"] = {"patchy_ksz": parts["patchy_ksz"]}
        del parts
        if "tau" in common and self.cfg["output"]["write_tau"]:
            write_map(out_dir / "tau.fits", g.harm2map(common.pop("tau")), g, dtype=dtype, wcs=wcs,
                      unit="", header_cards={"CONTENT": "patchy-kSZ modulation tau", "SEED": seed})
        if "patchy_ksz" in common.get("parts_kept", {}):
            write_map(out_dir / "patchy_ksz.fits",
                      g.harm2map(common["parts_kept"].pop("patchy_ksz")), g, dtype=dtype, wcs=wcs,
                      header_cards={"CONTENT": "patchy kSZ, unbeamed", "SEED": seed})
        common.pop("parts_kept", None)
        common.pop("tau", None)
        bar.update(1)
        hits = self.hits(seed)
        if hits is not None:
            write_map(out_dir / "hits.fits", hits, g, unit="relative hits", dtype=np.float32, wcs=wcs)
        write_map(out_dir / "mask.fits", self.mask(), g, unit="", dtype=np.float32, wcs=wcs)
        bar.update(1)

        written, coadds = [], {}
        for ch in self.instrument.channels:
            parts = {}
            sky = self.channel_sky(common, ch, parts)
            measured["channels"][ch.name] = {k: binner.spectrum(v).tolist()
                                             for k, v in parts.items()}
            del parts
            signal = self.beamed_map(sky, ch)
            del sky
            coadd = np.zeros(g.shape) if preview else None
            first = None
            for k in range(self.n_splits):
                path = maps_dir / f"{ch.name}_split{k}.fits"
                if ch.shared_splits and first is not None:
                    _copy_atomic(first, path)
                else:
                    m = signal + self.noise(seed, ch, k, hits)
                    if fmask is not None:
                        m = g.harm2map(g.map2harm(m) * fmask)
                    write_map(path, m, g, dtype=dtype, wcs=wcs,
                              header_cards={"CHANNEL": ch.name, "SPLIT": k, "FREQ": ch.freq_ghz,
                                            "FWHM": ch.fwhm_arcmin, "SEED": seed})
                    if coadd is not None:
                        coadd += m if not ch.shared_splits else m * self.n_splits
                    first = path
                written.append(str(path.relative_to(out_dir)))
                bar.update(1)
            if coadd is not None:
                coadds[ch.name] = (coadd / self.n_splits)[::4, ::4].astype(np.float32)
            del signal
        bar.close()
        self._write_catalog(out_dir / "catalog.npz", common)
        truth = self._truth(seed, common["info"], measured, written, time.time() - t0)
        spectra = {f"{ch.name}__{k}": v for ch in self.instrument.channels
                   for k, v in self.expected_spectra(ch).items()}
        spectra["cl_tautau"] = self.cl_tautau
        spectra["cl_pksz"] = self.cl_pksz
        with atomic_path(out_dir / "truth_spectra.npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **spectra)
        with atomic_path(out_dir / "truth.json") as tmp:
            tmp.write_text(json.dumps(truth, indent=1))
        if preview:
            self._preview(out_dir, coadds, measured, truth)
        return truth

    def _write_catalog(self, path, common) -> None:
        """Truth catalogue (npz, no pickles) of bright sources and of clusters.

        ``{radio,dusty}_{y_arcmin,x_arcmin,s_ref_jy,<sed params>,flux_<channel>_jy}`` for
        sources with S_ref ≥ ``output.catalog_min_mjy``; ``clusters_{y_arcmin,x_arcmin,
        y_arcmin2,theta500_arcmin}`` for Y ≥ ``output.catalog_min_y_arcmin2``; positions
        from the map's first-pixel corner (pixel (i, j) spans [i, i+1) × res).
        """
        out = {}
        smin = self.cfg["output"]["catalog_min_mjy"] * 1e-3
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if name not in common:
                continue
            cat = common[name]
            sel = cat.s_ref >= smin
            out[f"{name}_y_arcmin"] = cat.y_arcmin[sel]
            out[f"{name}_x_arcmin"] = cat.x_arcmin[sel]
            out[f"{name}_s_ref_jy"] = cat.s_ref[sel]
            out[f"{name}_nu_ref_ghz"] = np.array(pop.nu_ref)
            for k, v in cat.params.items():
                out[f"{name}_{k}"] = v[sel]
            for ch in self.instrument.channels:
                out[f"{name}_flux_{ch.name}_jy"] = pop.flux(cat, ch.freq_ghz)[sel]
        if "clusters" in common:
            cat = common["clusters"]
            sel = cat.y_int >= self.cfg["output"]["catalog_min_y_arcmin2"]
            out["clusters_y_arcmin"] = cat.y_arcmin[sel]
            out["clusters_x_arcmin"] = cat.x_arcmin[sel]
            out["clusters_y_arcmin2"] = cat.y_int[sel]
            out["clusters_theta500_arcmin"] = cat.theta500[sel]
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **out)

    def _truth(self, seed, info, measured, written, elapsed) -> dict:
        g = self.geometry
        comp = self.cfg["components"]
        step = 20
        ell_s = self.ell[::step]
        chans = []
        injected = {"ell": ell_s.tolist(), "channels": {}}
        d3000 = {}
        for ch in self.instrument.channels:
            d = asdict(ch)
            d["split_noise_uk_arcmin"] = ch.split_noise_uk_arcmin(self.n_splits)
            chans.append(d)
            ex = self.expected_spectra(ch)
            injected["channels"][ch.name] = {k: v[::step].tolist() for k, v in ex.items()}
            d3000[ch.name] = {k: float(v[3000] * 3000 * 3001 / (2 * np.pi))
                              for k, v in ex.items() if v.size > 3000 and k != "noise_split"}
            for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
                cut = comp[name]["s_cal_mjy"]
                if self.enabled(name) and cut is not None:
                    d3000[ch.name][f"{name}_below_s_cal"] = float(
                        pop.cl_uk(ch.freq_ghz, s_cut=cut * 1e-3) * 3000 * 3001 / (2 * np.pi))
        streams = ([["cmb", "unlensed"], ["cmb", "phi"], ["patchy_ksz", "g"],
                    ["patchy_ksz", "tau"], ["late_ksz"], ["tsz"], ["cib_clustered"], ["radio"],
                    ["dusty"], ["hits"]]
                   + [["noise", c.name, k] for c in self.instrument.channels
                      for k in range(1 if c.shared_splits else self.n_splits)])
        return {
            "seed": seed,
            "streams": {"generator": "numpy PCG64 from SeedSequence(seed, spawn_key=keys(names))",
                        "names": streams},
            "geometry": {"shape": list(g.shape), "res_arcmin": g.res_arcmin,
                         "area_sr": g.area, "lmax": self.lmax,
                         "ra0_deg": self.cfg["geometry"]["ra0_deg"],
                         "dec0_deg": self.cfg["geometry"]["dec0_deg"], "projection": "CAR"},
            "instrument": {"preset": self.instrument.name, "n_splits": self.n_splits,
                           "fourier_mask": self.instrument.fourier_mask,
                           "fourier_mask_applied": bool(self.cfg["output"]["apply_fourier_mask"]),
                           "channels": chans},
            "components": {
                name: {**copy.deepcopy(comp[name]),
                       **({"n_drawn": info.get(f"n_{name}")} if f"n_{name}" in info else {})}
                for name in ("cmb", "patchy_ksz", "late_ksz", "tsz", "radio", "dusty",
                             "cib_clustered")
            } | {"point_sources": comp["point_sources"]},
            "n_clusters": info.get("n_clusters"),
            "patchy_ksz_clipped_fraction": info.get("patchy_ksz_clipped_fraction"),
            "d3000_injected": d3000,
            "units": {"maps": "uK_CMB", "spectra": "uK_CMB^2 (raw C_ell, unbeamed)",
                      "cl_tautau": "dimensionless"},
            "injected_spectra": injected,
            "measured_spectra": measured,
            "maps": written,
            "config": self.cfg,
            "elapsed_s": elapsed,
        }

    def _preview(self, out_dir, coadds, measured, truth):
        import matplotlib  # noqa: PLC0415

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # noqa: PLC0415

        n = len(coadds)
        fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.4), squeeze=False)
        for ax, (name, m) in zip(axes[0], coadds.items(), strict=True):
            v = np.percentile(np.abs(m), 99)
            im = ax.imshow(m, origin="lower", cmap="RdBu_r", vmin=-v, vmax=v)
            ax.set_title(f"{name} coadd (μK)")
            ax.set_xticks([])
            ax.set_yticks([])
            fig.colorbar(im, ax=ax, fraction=0.046)
        fig.tight_layout()
        with atomic_path(out_dir / "preview_maps.png") as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(7, 5))
        lc = np.asarray(measured["ell_centers"])
        fac = lc * (lc + 1) / (2 * np.pi)
        ell = np.asarray(truth["injected_spectra"]["ell"], float)
        ref = self.instrument.channels[0].name
        for ch in self.instrument.channels:
            if abs(ch.freq_ghz - 150) < abs(self.instrument.channel(ref).freq_ghz - 150):
                ref = ch.name
        inj = truth["injected_spectra"]["channels"][ref]
        meas = {**measured["bb"], **measured["channels"][ref]}
        for i, (k, v) in enumerate(meas.items()):
            col = f"C{i % 10}"
            ax.plot(lc, fac * np.asarray(v), "o", ms=3, color=col, label=f"{k} (sim)")
            if k in inj:
                ax.plot(ell, ell * (ell + 1) / (2 * np.pi) * np.asarray(inj[k]), "-", color=col,
                        lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(1e-2, 1e4)
        ax.set_xlabel("ℓ")
        ax.set_ylabel("D_ℓ [μK²]")
        ax.set_title(f"components at {ref}: points = this sky, lines = input")
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        with atomic_path(out_dir / "preview_spectra.png") as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        plt.close(fig)


class _progress:
    def __init__(self, enabled, total):
        self.bar = None
        if enabled:
            from tqdm import tqdm  # noqa: PLC0415

            self.bar = tqdm(total=total, desc="simulate", unit="map")

    def update(self, n=1):
        if self.bar is not None:
            self.bar.update(n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _copy_atomic(src, dst):
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def simulate(config=None, out_dir=None, seed=None, preview=False, progress=False) -> dict:
    """Validate ``config`` (path, dict or None = shipped default) and run one simulation."""
    if out_dir is None:
        raise ValueError("out_dir must be given")
    return SkySimulator(load_config(config)).run(out_dir, seed=seed, preview=preview,
                                                 progress=progress)

