"""The ``ksztri sources`` pipeline: find, subtract (and optionally inpaint) sources and clusters.

Input: ``MAPS/maps/{channel}_split{k}.fits`` (μK_CMB, as ``ksztri simulate`` writes them;
a folder holding the FITS files directly also works). Every channel must have the same
splits 0 … m−1 and every map the same geometry. Band centres and beams come from the
config (``channels``), else from the FITS cards FREQ/FWHM, else from the instrument preset.

Steps (on the split average of each channel; models are sky, so the same model is
subtracted from every split):

1. point sources per channel (single-channel matched filter, S/N > ``sources.snr_min``,
   default 4), with joint amplitudes and two noise passes (:mod:`.sources`);
2. point-source models subtracted; tSZ clusters found with the multi-frequency matched
   filter over ``clusters.channels`` and a family of θ500 (S/N > ``clusters.snr_min``,
   default 5; :mod:`.clusters`); cluster models subtracted from every channel;
3. (``holes.enabled``, default on) the brightest sources (S/N above ``holes.snr``,
   default 10, in any of ``holes.channels``, default those below 200 GHz; optionally flux
   above ``holes.flux_mjy``) and clusters
   (S/N above ``holes.cluster_snr``, default 10) get holes of ``holes.radius_arcmin``
   (default 6′), filled by constrained realisations (:mod:`.inpaint`), in every channel at
   the same positions (:mod:`.holes`; the paper's SNR > 10 objects, ``docs/preprocess.md``).

Memory: detection uses each channel's split coadd (streamed from the files); the
subtraction, inpainting and writing hold one channel's splits at a time.

Output (``OUT``; everything is written into a temporary sibling folder first and moved
into place only when all of it succeeded): ``maps/{channel}_split{k}.fits`` (same names),
``point_sources.fits`` and ``clusters.fits`` (astropy tables with units), ``holes.fits``
(apodized hole weight, when holes are on), ``sources_summary.json`` and with ``plots``
``sources_snr.png``.

The config (:data:`SCHEMA`) is validated into a frozen object read by attribute
(:func:`load_sources_config`; ``docs/conventions.md``, "Configuration objects").
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import ConfigError, Field, as_dict, at_least, load_yaml, positive, validate_config
from ..instruments import get_instrument
from ..seds import tsz_sed, uk_per_jy_sr
from ..seeding import stream
from .clusters import cluster_model_harm, find_clusters
from .holes import hole_centres, hole_channels
from .inpaint import inpaint_splits
from .map_files import check_map_data, read_map_file, require_power
from .source_output import write_sources
from .sources import (
    FilterSettings,
    _valid_region,
    beam_grid,
    find_point_sources,
    kept_modes,
    point_source_model_harm,
    source_table,
)
from .splitmaps import find_split_maps

__all__ = ["SCHEMA", "SourceResult", "filter_settings", "load_sources_config", "find_sources",
           "subtract_sources", "run_sources"]


def _F(kind=float, default=None, **kw):
    return Field(kind, default=default, **kw)


def _pos(default, **kw) -> Field:
    return positive(float, default=default, **kw)


SCHEMA = {
    "instrument": _F(str, None, nullable=True,
                     doc="preset for band centres/beams when neither config nor FITS cards give them"),
    "channels": _F(dict, {}, doc="{name: {freq_ghz, fwhm_arcmin}} overrides"),
    "use_channels": _F(list, None, nullable=True, doc="subset of the channels found; null = all"),
    "filter": {
        "lmin": at_least(0, float, default=100.0),
        "lmax": _pos(None, nullable=True),
        "fourier_mask": _F(list, None, nullable=True,
                           check=lambda v: len(v) == 2 and all(isinstance(x, (int, float)) and x >= 0
                                                               for x in v),
                           why="must be [lx_cut, ly_cut] ≥ 0"),
        "smooth_window": at_least(5, int, default=301),
        "bin_width": _pos(None, nullable=True),
        "local_noise_arcmin": _pos(30.0, nullable=True),
        "periodic": _F(bool, True),
        "edge_arcmin": at_least(0, float, default=0.0),
        "passes": _F(int, 2, check=lambda v: 1 <= v <= 5, why="must be 1 … 5"),
        "mask_file": _F(str, None, nullable=True,
                        doc="window FITS (relative to --maps): detections only where it is ≥ mask_min"),
        "mask_min": _F(float, 0.5, check=lambda v: 0 <= v <= 1, why="must be in [0, 1]"),
        "mask_apod_arcmin": at_least(0, float, default=30.0,
                                     doc="taper of the written mask.fits inside the searched pixels"),
    },
    "sources": {
        "enabled": _F(bool, True),
        "snr_min": _pos(4.0),
        "deblend_arcmin": _pos(None, nullable=True),
        "channels": _F(list, None, nullable=True),
    },
    "clusters": {
        "enabled": _F(bool, True),
        "snr_min": _pos(5.0),
        "theta500_arcmin": _F(list, [0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0],
                              check=lambda v: len(v) > 0 and all(isinstance(x, (int, float))
                                                                 and x > 0 for x in v),
                              why="must be a non-empty list of sizes > 0"),
        "deblend_arcmin": _pos(3.0),
        "channels": _F(list, None, nullable=True, doc="null = every channel below 200 GHz"),
    },
    "holes": {
        "enabled": _F(bool, True),
        "snr": _pos(10.0, nullable=True, doc="point sources above this S/N in any channel; null = none"),
        "flux_mjy": _pos(None, nullable=True, doc="also sources above this flux in any channel"),
        "channels": _F(list, None, nullable=True,
                       doc="channels whose point sources select holes; null = every channel below 200 GHz"),
        "cluster_snr": _pos(10.0, nullable=True),
        "radius_arcmin": _pos(6.0),
        "context_arcmin": _pos(4.0),
        "apod_arcmin": at_least(0, float, default=1.0),
        "seed": at_least(0, int, default=0),
    },
}


def load_sources_config(cfg=None):
    """Validate a config (path, mapping, config object or None = defaults) against
    :data:`SCHEMA`: a frozen object read by attribute (``cfg.holes.radius_arcmin``;
    :func:`~ksztri_infer.config.as_dict` gives the mapping back)."""
    if cfg is None:
        cfg = {}
    elif not isinstance(cfg, Mapping) and not hasattr(cfg, "__dataclass_fields__"):
        cfg = load_yaml(cfg)
    cfg = validate_config(dict(cfg) if isinstance(cfg, Mapping) else cfg, SCHEMA, "SourcesConfig")
    for name, spec in cfg.channels.items():
        if not isinstance(spec, Mapping) or set(spec) - {"freq_ghz", "fwhm_arcmin"}:
            raise ConfigError(f"config key channels.{name} must be a mapping with freq_ghz/fwhm_arcmin")
        for k, v in spec.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"config key channels.{name}.{k} must be > 0, got {v!r}")
    return cfg


def _channel_specs(cfg, names, cards):
    preset = None
    if cfg.instrument is not None:
        try:
            preset = get_instrument(cfg.instrument)
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"config key instrument: {exc}") from exc
    unknown = set(cfg.channels) - set(names)
    if unknown:
        raise ConfigError(f"config key channels names channel(s) {sorted(unknown)} that have no maps "
                          f"(found {names})")
    specs = {}
    for ch in names:
        spec = dict(cards.get(ch, {}))
        if preset is not None and ch in preset.channel_names:
            c = preset.channel(ch)
            spec.setdefault("freq_ghz", c.freq_ghz)
            spec.setdefault("fwhm_arcmin", c.fwhm_arcmin)
        spec.update(cfg.channels.get(ch, {}))
        for key in ("freq_ghz", "fwhm_arcmin"):
            if key not in spec or not np.isfinite(spec[key]) or spec[key] <= 0:
                raise ValueError(f"channel {ch}: no valid {key} (give channels.{ch}.{key} in the "
                                 "config, FREQ/FWHM FITS cards, or an instrument preset)")
        specs[ch] = spec
    return specs


def _select(names, wanted, key):
    if wanted is None:
        return list(names)
    bad = [w for w in wanted if w not in names]
    if bad:
        raise ValueError(f"config key {key} names channel(s) {bad} that have no maps (found {names})")
    return list(wanted)


@dataclass
class SourceResult:
    """What source and cluster finding found, and the models to subtract (in memory).

    ``channels``: the channels processed (names, in order); ``specs``: their
    ``{freq_ghz, fwhm_arcmin}``; ``models``: per channel the harmonic (beam-convolved,
    μK·sr) model of every detected source and cluster, subtracted from every split;
    ``point_sources`` / ``clusters``: the detections (:class:`~.sources.Detections`;
    clusters ``None`` when cluster finding is off); ``tables``: the point-source tables
    per channel; ``snr_maps``: S/N maps per channel (and ``clusters``); ``sigma_mjy``: the
    point-source flux noise per channel; ``holes``: the hole centres (pixels, y and x);
    ``hole_weight``: the apodized hole weight (``None`` without holes); ``searched``: the
    pixels searched for detections (bool, None = all; :mod:`.search_mask`); ``summary``: what
    ``sources_summary.json`` holds (less ``elapsed_s``); ``cfg``: the validated config
    object (:func:`load_sources_config`).
    """

    geometry: object
    n_splits: int
    cfg: object
    channels: list
    specs: dict
    models: dict
    point_sources: dict
    clusters: object
    tables: list
    snr_maps: dict
    sigma_mjy: dict
    holes: tuple
    hole_weight: np.ndarray | None
    summary: dict = field(default_factory=dict)
    searched: np.ndarray | None = None

    def cleaned(self, split_set, channel: str) -> list:
        """The splits of ``channel`` with the models subtracted (and the holes inpainted,
        in the hole channels only: :func:`~.holes.hole_channels`).

        The inpainting of a channel draws from ``stream(holes.seed, "inpaint", channel)``:
        the same numbers whatever the other channels are, and in whatever order.
        """
        return self.cleaned_and_inpainter(split_set, channel)[0]

    def cleaned_and_inpainter(self, split_set, channel: str) -> tuple:
        """:meth:`cleaned` and the split mean's inpainter that filled it
        (:func:`~.inpaint.mean_inpainter`; None without holes): the foreground residual
        of an inpainted sky fills its holes with it (``docs/foregrounds.md``, "Holes")."""
        g, h = self.geometry, self.cfg.holes
        mod = g.harm2map(self.models[channel])
        out = [split_set.read(channel, k) - mod for k in range(self.n_splits)]
        del mod
        inp = None
        if h.enabled and channel in hole_channels(h, self.specs):
            hy, hx = self.holes
            out, inp = inpaint_splits(g, out, hy, hx, h.radius_arcmin, h.context_arcmin,
                                      stream(h.seed, "inpaint", channel), self.cfg.filter.smooth_window,
                                      return_inpainter=True)
        return out, inp


@dataclass(frozen=True)
class _Plan:
    """The channels of a run checked against the maps: ``names`` processed, their
    ``specs``, the filter ``settings``, the point-source and the cluster channels."""

    names: list
    specs: dict
    settings: FilterSettings
    src_names: list
    cl_names: list
    hole_names: list


def filter_settings(cfg) -> FilterSettings:
    """The :class:`~.sources.FilterSettings` of a validated config's ``filter`` section."""
    f = cfg.filter
    return FilterSettings(lmin=f.lmin, lmax=f.lmax,
                          fourier_mask=None if f.fourier_mask is None else tuple(f.fourier_mask),
                          smooth_window=f.smooth_window, bin_width=f.bin_width,
                          local_noise_arcmin=f.local_noise_arcmin, periodic=f.periodic,
                          edge_arcmin=f.edge_arcmin, passes=f.passes)


def _plan(cfg, split_set) -> _Plan:
    """Validate the config against the maps: channels, their specs, the filter settings."""
    cards = {ch: {k: float(h[c]) for k, c in (("freq_ghz", "FREQ"), ("fwhm_arcmin", "FWHM"))
                  if c in h}
             for ch, h in split_set.headers.items()}
    names = _select(sorted(split_set.channels), cfg.use_channels, "use_channels")
    specs = _channel_specs(cfg, names, cards)
    f = cfg.filter
    settings = filter_settings(cfg)
    lmax = split_set.geometry.nyquist if f.lmax is None else f.lmax
    if not f.lmin < lmax:
        raise ConfigError(f"config key filter.lmin = {f.lmin:g} must be below filter.lmax = {lmax:g}"
                          + (" (the maps' Nyquist)" if f.lmax is None else ""))
    src_names = _select(names, cfg.sources.channels, "sources.channels")
    cl_names = cfg.clusters.channels
    if cl_names is None:
        cl_names = [c for c in names if specs[c]["freq_ghz"] < 200.0]
    cl_names = _select(names, cl_names, "clusters.channels")
    for c in cl_names:
        if abs(float(tsz_sed(specs[c]["freq_ghz"]))) < 1e-3:
            raise ValueError(f"clusters.channels: {c} at {specs[c]['freq_ghz']} GHz sits at the tSZ null")
    return _Plan(names, specs, settings, src_names, cl_names,
                 _select(names, hole_channels(cfg.holes, specs), "holes.channels"))


@dataclass
class _Found:
    """Detections of one run so far: per channel the summed ``models`` (harmonic), the
    point-source ``dets``, ``tables``, S/N maps and flux noise (mJy); ``clusters``."""

    models: dict
    dets: dict = field(default_factory=dict)
    tables: list = field(default_factory=list)
    snr_maps: dict = field(default_factory=dict)
    sigmas: dict = field(default_factory=dict)
    clusters: object = None


def _coadds(split_set, names) -> dict:
    """Per channel the harmonic split coadd (splits streamed: one map in memory at a time)."""
    geom, n_splits = split_set.geometry, split_set.n_splits
    coadd_h = {}
    for c in names:
        acc = split_set.read(c, 0)
        for k in range(1, n_splits):
            acc += split_set.read(c, k)
        coadd_h[c] = geom.map2harm(acc / n_splits)
        del acc
    return coadd_h


def _require_power(split_set, geom, plan: _Plan, coadd_h) -> None:
    """Every channel's coadd has power in the filter's range (``docs/preprocess.md``,
    "Split maps": maps empty there cannot hold a detection)."""
    kept, s = kept_modes(geom, plan.settings), plan.settings
    where = f"in the filter range {s.lmin:g} ≤ ℓ ≤ {'Nyquist' if s.lmax is None else f'{s.lmax:g}'}"
    for c in plan.names:
        require_power(split_set, c, coadd_h[c], kept, where)


def _find_point_sources(cfg, geom, plan: _Plan, coadd_h, found: _Found, valid, w2) -> None:
    """Point sources of every point-source channel, their models added to ``found``."""
    specs, src = plan.specs, cfg.sources
    for c in plan.src_names:
        u = float(uk_per_jy_sr(specs[c]["freq_ghz"]))
        det, snr, mf = find_point_sources(geom, coadd_h[c], specs[c]["fwhm_arcmin"], u, plan.settings,
                                          src.snr_min, src.deblend_arcmin, valid, w2)
        found.models[c] += point_source_model_harm(geom, det, beam_grid(geom, specs[c]["fwhm_arcmin"]), u)
        found.tables.append(source_table(geom, det, c, specs[c]["freq_ghz"]))
        found.dets[c] = det
        found.snr_maps[c] = snr
        found.sigmas[c] = mf.sigma * 1e3


def _find_clusters(cfg, geom, plan: _Plan, coadd_h, found: _Found, valid, w2) -> None:
    """tSZ clusters in the cluster channels (point-source models subtracted), their models
    added to every channel of ``found``."""
    cc, specs, names = cfg.clusters, plan.specs, plan.names
    harms = [coadd_h[c] - found.models[c] for c in plan.cl_names]
    cl_det, snr, _ = find_clusters(geom, harms, [specs[c]["freq_ghz"] for c in plan.cl_names],
                                   [specs[c]["fwhm_arcmin"] for c in plan.cl_names],
                                   cc.theta500_arcmin, plan.settings, cc.snr_min,
                                   cc.deblend_arcmin, valid, w2)
    found.snr_maps["clusters"] = snr
    cmods = cluster_model_harm(geom, cl_det, [specs[c]["freq_ghz"] for c in names],
                               [specs[c]["fwhm_arcmin"] for c in names])
    for c, m in zip(names, cmods):
        found.models[c] += m
    found.clusters = cl_det


def find_sources(split_set, cfg=None, window: np.ndarray | None = None) -> SourceResult:
    """Find point sources and clusters in ``split_set`` and build their models (no file).

    ``split_set``: a :class:`~.splitmaps.SplitMapSet` or :class:`~.splitmaps.ArraySplitMaps`;
    ``cfg``: a config (path, mapping, config object or ``None`` = defaults); ``window``: the
    apodized window whose pixels ≥ ``filter.mask_min`` may hold detections (default:
    everywhere).
    """
    cfg = load_sources_config(cfg)
    geom, n_splits = split_set.geometry, split_set.n_splits
    if getattr(geom, "kernel_form", "cartesian") == "casimir":  # CAR maps: docs/sphere.md
        from .sphere_pipeline import find_sources_car

        _check_window(window, geom)
        return find_sources_car(split_set, cfg, window)
    plan = _plan(cfg, split_set)
    valid, w2 = None, 1.0
    if window is not None:
        window = np.asarray(window)
        if window.shape != geom.shape:
            raise ValueError(f"filter.mask_file has shape {window.shape}, maps have {geom.shape}")
        valid = window >= cfg.filter.mask_min

    # detection works on the split coadds
    coadd_h = _coadds(split_set, plan.names)
    _require_power(split_set, geom, plan, coadd_h)
    found = _Found({c: np.zeros(geom.hshape, complex) for c in plan.names})
    if cfg.sources.enabled:
        _find_point_sources(cfg, geom, plan, coadd_h, found, valid, w2)
    if cfg.clusters.enabled and plan.cl_names:
        _find_clusters(cfg, geom, plan, coadd_h, found, valid, w2)
    del coadd_h
    hole_dets = {c: found.dets[c] for c in plan.hole_names if c in found.dets}
    hy, hx, weight = hole_centres(cfg.holes, geom, hole_dets, found.clusters)
    summary = {
        "channels": {c: plan.specs[c] for c in plan.names},
        "n_splits": n_splits,
        "n_point_sources": {c: len(d) for c, d in found.dets.items()},
        "point_source_sigma_mjy": found.sigmas,
        "n_clusters": 0 if found.clusters is None else len(found.clusters),
        "cluster_channels": plan.cl_names if cfg.clusters.enabled else [],
        "n_holes": int(hy.size),
        "config": as_dict(cfg),
        "elapsed_s": None,
    }
    return SourceResult(geom, n_splits, cfg, plan.names, plan.specs, found.models, found.dets,
                        found.clusters, found.tables, found.snr_maps, found.sigmas, (hy, hx), weight,
                        summary, _valid_region(geom, plan.settings, valid))


def _check_window(window, geom) -> None:
    if window is not None and np.shape(window) != tuple(geom.shape):
        raise ValueError(f"filter.mask_file has shape {np.shape(window)}, maps have {geom.shape}")


def subtract_sources(split_set, cfg=None, window: np.ndarray | None = None):
    """:func:`find_sources`, then every channel's cleaned splits, all in memory.

    Returns ``(result, maps)`` with ``maps[channel]`` the list of cleaned split maps
    (μK_CMB, float64) — what ``ksztri sources`` writes to ``OUT/maps/``.
    """
    result = find_sources(split_set, cfg, window)
    return result, {c: result.cleaned(split_set, c) for c in result.channels}


def run_sources(cfg, maps_dir, out_dir, plots: bool = False) -> dict:
    """Run the pipeline (see module doc); returns the summary dict written to the output.

    Validates (config, maps, output path), computes in memory (:func:`find_sources`),
    then writes everything through :class:`~ksztri_infer.flatsky.io.atomic_dir`.
    """
    t0 = time.time()
    cfg = load_sources_config(cfg)
    f = cfg.filter
    # the backend from the maps' KSZBACK card (no card: flat, as before); CAR alms to filter.lmax
    split_set = find_split_maps(maps_dir, kind="header", lmax=f.lmax)
    window = None
    if f.mask_file is not None:
        mp = Path(f.mask_file)
        mp = mp if mp.is_absolute() else Path(maps_dir) / mp
        mg, window, _ = read_map_file(mp, "filter.mask_file")
        check_map_data(window, mp, "filter.mask_file", constant_ok=True)
        if mg.shape != split_set.geometry.shape:
            raise ValueError(f"filter.mask_file {mp} has shape {mg.shape}, maps have "
                             f"{split_set.geometry.shape}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out {out_dir} exists and is not a folder")
    result = find_sources(split_set, cfg, window)
    write_sources(result, split_set, out_dir, plots, t0)
    return result.summary
