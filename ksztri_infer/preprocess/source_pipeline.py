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
3. optionally (``holes.enabled``) the brightest sources (flux above ``holes.flux_mjy`` in
   any channel) and clusters (S/N above ``holes.cluster_snr``) get holes of
   ``holes.radius_arcmin``, filled by constrained realisations (:mod:`.inpaint`), in every
   channel at the same positions.

Memory: detection uses each channel's split coadd (streamed from the files); the
subtraction, inpainting and writing hold one channel's splits at a time.

Output (``OUT``; everything is written into a temporary sibling folder first and moved
into place only when all of it succeeded): ``maps/{channel}_split{k}.fits`` (same names),
``point_sources.fits`` and ``clusters.fits`` (astropy tables with units), ``holes.fits``
(apodized hole weight, when holes are on), ``sources_summary.json`` and with ``plots``
``sources_snr.png``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import ConfigError, Field, load_yaml, validate
from ..flatsky import ARCMIN, read_map
from ..instruments import get_instrument
from ..seds import tsz_sed, uk_per_jy_sr
from ..seeding import stream
from .clusters import cluster_model_harm, find_clusters
from .inpaint import hole_weight, inpaint_splits
from .source_output import write_sources
from .sources import (
    FilterSettings,
    beam_grid,
    find_point_sources,
    point_source_model_harm,
    source_table,
)
from .splitmaps import find_split_maps

__all__ = ["SCHEMA", "SourceResult", "load_sources_config", "find_sources", "subtract_sources",
           "run_sources"]


def _pos(v):
    return v > 0


def _F(kind=float, default=None, **kw):
    return Field(kind, default=default, **kw)


POS = dict(check=_pos, why="must be > 0")

SCHEMA = {
    "instrument": _F(str, None, nullable=True,
                     doc="preset for band centres/beams when neither config nor FITS cards give them"),
    "channels": _F(dict, {}, doc="{name: {freq_ghz, fwhm_arcmin}} overrides"),
    "use_channels": _F(list, None, nullable=True, doc="subset of the channels found; null = all"),
    "filter": {
        "lmin": _F(float, 100.0, check=lambda v: v >= 0, why="must be ≥ 0"),
        "lmax": _F(float, None, nullable=True, **POS),
        "fourier_mask": _F(list, None, nullable=True,
                           check=lambda v: len(v) == 2 and all(isinstance(x, (int, float)) and x >= 0
                                                               for x in v),
                           why="must be [lx_cut, ly_cut] ≥ 0"),
        "smooth_window": _F(int, 301, check=lambda v: v >= 5, why="must be ≥ 5"),
        "bin_width": _F(float, None, nullable=True, **POS),
        "local_noise_arcmin": _F(float, 30.0, nullable=True, **POS),
        "periodic": _F(bool, True),
        "edge_arcmin": _F(float, 0.0, check=lambda v: v >= 0, why="must be ≥ 0"),
        "passes": _F(int, 2, check=lambda v: 1 <= v <= 5, why="must be 1 … 5"),
        "mask_file": _F(str, None, nullable=True,
                        doc="window FITS (relative to --maps): detections only where it is ≥ mask_min"),
        "mask_min": _F(float, 0.5, check=lambda v: 0 <= v <= 1, why="must be in [0, 1]"),
    },
    "sources": {
        "enabled": _F(bool, True),
        "snr_min": _F(float, 4.0, **POS),
        "deblend_arcmin": _F(float, None, nullable=True, **POS),
        "channels": _F(list, None, nullable=True),
    },
    "clusters": {
        "enabled": _F(bool, True),
        "snr_min": _F(float, 5.0, **POS),
        "theta500_arcmin": _F(list, [0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0],
                              check=lambda v: len(v) > 0 and all(isinstance(x, (int, float))
                                                                 and x > 0 for x in v),
                              why="must be a non-empty list of sizes > 0"),
        "deblend_arcmin": _F(float, 3.0, **POS),
        "channels": _F(list, None, nullable=True, doc="null = every channel below 200 GHz"),
    },
    "holes": {
        "enabled": _F(bool, False),
        "flux_mjy": _F(float, 50.0, nullable=True, **POS),
        "cluster_snr": _F(float, None, nullable=True, **POS),
        "radius_arcmin": _F(float, 3.0, **POS),
        "context_arcmin": _F(float, 4.0, **POS),
        "apod_arcmin": _F(float, 1.0, check=lambda v: v >= 0, why="must be ≥ 0"),
        "seed": _F(int, 0, check=lambda v: v >= 0, why="must be ≥ 0"),
    },
}



def load_sources_config(cfg=None) -> dict:
    """Validate a config (path, mapping or None = defaults) against :data:`SCHEMA`."""
    if cfg is None:
        cfg = {}
    elif not isinstance(cfg, dict):
        cfg = load_yaml(cfg)
    cfg = validate(cfg, SCHEMA)
    for name, spec in cfg["channels"].items():
        if not isinstance(spec, dict) or set(spec) - {"freq_ghz", "fwhm_arcmin"}:
            raise ConfigError(f"config key channels.{name} must be a mapping with freq_ghz/fwhm_arcmin")
        for k, v in spec.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"config key channels.{name}.{k} must be > 0, got {v!r}")
    return cfg


def _channel_specs(cfg, names, cards):
    preset = None
    if cfg["instrument"] is not None:
        preset = get_instrument(cfg["instrument"])
    unknown = set(cfg["channels"]) - set(names)
    if unknown:
        raise ValueError(f"config channels {sorted(unknown)} have no maps (found {names})")
    specs = {}
    for ch in names:
        spec = dict(cards.get(ch, {}))
        if preset is not None and ch in preset.channel_names:
            c = preset.channel(ch)
            spec.setdefault("freq_ghz", c.freq_ghz)
            spec.setdefault("fwhm_arcmin", c.fwhm_arcmin)
        spec.update(cfg["channels"].get(ch, {}))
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
    ``hole_weight``: the apodized hole weight (``None`` without holes); ``summary``: what
    ``sources_summary.json`` holds (less ``elapsed_s``).
    """

    geometry: object
    n_splits: int
    cfg: dict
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

    def cleaned(self, split_set, channel: str) -> list:
        """The splits of ``channel`` with the models subtracted (and the holes inpainted).

        The inpainting of a channel draws from ``stream(holes.seed, "inpaint", channel)``:
        the same numbers whatever the other channels are, and in whatever order.
        """
        g, h = self.geometry, self.cfg["holes"]
        mod = g.harm2map(self.models[channel])
        out = [split_set.read(channel, k) - mod for k in range(self.n_splits)]
        del mod
        if h["enabled"]:
            hy, hx = self.holes
            out = inpaint_splits(g, out, hy, hx, h["radius_arcmin"], h["context_arcmin"],
                                 stream(h["seed"], "inpaint", channel),
                                 self.cfg["filter"]["smooth_window"])
        return out


def _plan(cfg, split_set):
    """Validate the config against the maps: channels, their specs, the filter settings."""
    cards = {ch: {k: float(h[c]) for k, c in (("freq_ghz", "FREQ"), ("fwhm_arcmin", "FWHM"))
                  if c in h}
             for ch, h in split_set.headers.items()}
    names = _select(sorted(split_set.channels), cfg["use_channels"], "use_channels")
    specs = _channel_specs(cfg, names, cards)
    f = cfg["filter"]
    settings = FilterSettings(lmin=f["lmin"], lmax=f["lmax"],
                              fourier_mask=None if f["fourier_mask"] is None else tuple(f["fourier_mask"]),
                              smooth_window=f["smooth_window"], bin_width=f["bin_width"],
                              local_noise_arcmin=f["local_noise_arcmin"], periodic=f["periodic"],
                              edge_arcmin=f["edge_arcmin"], passes=f["passes"])
    src_names = _select(names, cfg["sources"]["channels"], "sources.channels")
    cl_names = cfg["clusters"]["channels"]
    if cl_names is None:
        cl_names = [c for c in names if specs[c]["freq_ghz"] < 200.0]
    cl_names = _select(names, cl_names, "clusters.channels")
    for c in cl_names:
        if abs(float(tsz_sed(specs[c]["freq_ghz"]))) < 1e-3:
            raise ValueError(f"clusters.channels: {c} at {specs[c]['freq_ghz']} GHz sits at the tSZ null")
    return names, specs, settings, src_names, cl_names


def find_sources(split_set, cfg=None, window: np.ndarray | None = None) -> SourceResult:
    """Find point sources and clusters in ``split_set`` and build their models (no file).

    ``split_set``: a :class:`~.splitmaps.SplitMapSet` or :class:`~.splitmaps.ArraySplitMaps`;
    ``cfg``: a config (path, mapping or ``None`` = defaults); ``window``: the apodized
    window whose pixels ≥ ``filter.mask_min`` may hold detections (default: everywhere).
    """
    cfg = load_sources_config(cfg)
    geom, n_splits = split_set.geometry, split_set.n_splits
    names, specs, settings, src_names, cl_names = _plan(cfg, split_set)
    valid, w2 = None, 1.0
    if window is not None:
        window = np.asarray(window)
        if window.shape != geom.shape:
            raise ValueError(f"filter.mask_file has shape {window.shape}, maps have {geom.shape}")
        valid = window >= cfg["filter"]["mask_min"]

    # detection works on the split coadds; splits are streamed (one map in memory at a time)
    coadd_h = {}
    for c in names:
        acc = split_set.read(c, 0)
        for k in range(1, n_splits):
            acc += split_set.read(c, k)
        coadd_h[c] = geom.map2harm(acc / n_splits)
        del acc
    models = {c: np.zeros(geom.hshape, complex) for c in names}
    src_tables, src_dets, snr_maps, sigmas = [], {}, {}, {}
    if cfg["sources"]["enabled"]:
        for c in src_names:
            u = float(uk_per_jy_sr(specs[c]["freq_ghz"]))
            det, snr, mf = find_point_sources(geom, coadd_h[c], specs[c]["fwhm_arcmin"], u, settings,
                                              cfg["sources"]["snr_min"], cfg["sources"]["deblend_arcmin"],
                                              valid, w2)
            models[c] += point_source_model_harm(geom, det, beam_grid(geom, specs[c]["fwhm_arcmin"]), u)
            src_tables.append(source_table(geom, det, c, specs[c]["freq_ghz"]))
            src_dets[c] = det
            snr_maps[c] = snr
            sigmas[c] = mf.sigma * 1e3
    cl_det = None
    if cfg["clusters"]["enabled"] and cl_names:
        cc = cfg["clusters"]
        harms = [coadd_h[c] - models[c] for c in cl_names]
        cl_det, snr, _ = find_clusters(geom, harms, [specs[c]["freq_ghz"] for c in cl_names],
                                       [specs[c]["fwhm_arcmin"] for c in cl_names],
                                       cc["theta500_arcmin"], settings, cc["snr_min"],
                                       cc["deblend_arcmin"], valid, w2)
        snr_maps["clusters"] = snr
        cmods = cluster_model_harm(geom, cl_det, [specs[c]["freq_ghz"] for c in names],
                                   [specs[c]["fwhm_arcmin"] for c in names])
        for c, m in zip(names, cmods):
            models[c] += m
    del coadd_h

    # ------------------------------------------------------------ hole list
    hy, hx = np.zeros(0), np.zeros(0)
    weight = None
    h = cfg["holes"]
    if h["enabled"]:
        ys, xs = [], []
        if h["flux_mjy"] is not None:
            for c in sorted(src_dets):  # channel order must not move a hole
                det = src_dets[c]
                sel = det.amp * 1e3 > h["flux_mjy"]
                ys.append(det.iy[sel])
                xs.append(det.ix[sel])
        if h["cluster_snr"] is not None and cl_det is not None:
            sel = cl_det.snr > h["cluster_snr"]
            ys.append(cl_det.iy[sel])
            xs.append(cl_det.ix[sel])
        if ys:
            hy, hx = _unique_positions(np.concatenate(ys), np.concatenate(xs),
                                       h["radius_arcmin"] * ARCMIN / min(geom.res_yx))
        weight = hole_weight(geom, hy, hx, h["radius_arcmin"], h["apod_arcmin"])
    summary = {
        "channels": {c: specs[c] for c in names},
        "n_splits": n_splits,
        "n_point_sources": {c: len(d) for c, d in src_dets.items()},
        "point_source_sigma_mjy": sigmas,
        "n_clusters": 0 if cl_det is None else len(cl_det),
        "cluster_channels": cl_names if cfg["clusters"]["enabled"] else [],
        "n_holes": int(hy.size),
        "config": cfg,
        "elapsed_s": None,
    }
    return SourceResult(geom, n_splits, cfg, names, specs, models, src_dets, cl_det, src_tables,
                        snr_maps, sigmas, (hy, hx), weight, summary)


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
    split_set = find_split_maps(maps_dir)
    window = None
    f = cfg["filter"]
    if f["mask_file"] is not None:
        mp = Path(f["mask_file"])
        mp = mp if mp.is_absolute() else Path(maps_dir) / mp
        mg, window = read_map(mp)
        if mg.shape != split_set.geometry.shape:
            raise ValueError(f"filter.mask_file {mp} has shape {mg.shape}, maps have "
                             f"{split_set.geometry.shape}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out {out_dir} exists and is not a folder")
    result = find_sources(split_set, cfg, window)
    write_sources(result, split_set, out_dir, plots, t0)
    return result.summary


def _unique_positions(iy, ix, radius_px):
    """Merge hole centres closer than ``radius_px`` (keep the first)."""
    keep_y, keep_x = [], []
    for y, x in zip(iy, ix):
        if all(np.hypot(y - a, x - b) > radius_px for a, b in zip(keep_y, keep_x)):
            keep_y.append(y)
            keep_x.append(x)
    return np.array(keep_y, float), np.array(keep_x, float)
