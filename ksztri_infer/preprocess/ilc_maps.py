"""Map-level harmonic ILC: split maps in, per-split ILC maps, weights and spectra out.

For every channel the split maps are multiplied by the (apodized) mask and transformed.
Spectra of these beam-convolved maps are divided by w2, Savitzky–Golay smoothed and
then divided by the beams B_i B_j (smoothing before deconvolution, where the spectra are
smooth; equal to smoothing deconvolved spectra for locally slowly varying beams):

* ``cov_coadd``: auto/cross spectra of the split-averaged (coadded) channel maps — the
  covariance the weights minimise by default (``weights_from: coadd``);
* ``cov_split``: the average over splits of the within-split spectra;
* ``noise_split``: per-split noise, ``cov_split − cov_cross`` with the cross-split
  spectrum ``cov_cross = (m cov_coadd − cov_split)/(m − 1)`` (noise of channels whose
  splits are one shared map, Planck here, cancels from neither and is not in it).

Each variant's ILC of split k is Σ_i w_i(ℓ) T_i^k(l)/B_i(ℓ): a beam-deconvolved, masked
map band-limited to ``lmax``. Its total power for the K filter is wᵀ C w with C the
coadd covariance (``cl_tot``; the power of the coadded ILC map) or the per-split one
(``cl_tot_split``). Splits are streamed: at most one split of every channel is in memory.

The config (:data:`ILC_SCHEMA`) is validated into a frozen object read by attribute
(:func:`load_ilc_config`; ``docs/conventions.md``, "Configuration objects"); the maps'
geometry is used through the harmonic-backend protocol (``docs/harmonic_backend.md``).
"""

from __future__ import annotations

import dataclasses
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import ConfigError, Field, at_least, positive, validate_config
from ..flatsky.io import atomic_dir, write_map
from ..flatsky.spectra import gaussian_beam
from ..instruments import get_instrument
from ..maps_backend import band_limited, output_cards
from ..outputs import write_json
from ..readers import InputError, load_npz, require_finite
from .ilc import (
    VARIANTS,
    HarmonicILC,
    ILCChannel,
    deconvolve,
    deconvolve_spectra,
    fourier_kept_fraction,
    measure_cross_spectra,
)
from .ilc_coadd import coadd_pass, ilc_ivar_maps
from .ilc_plots import ilc_plots
from .map_files import read_json, require_power
from .splitmaps import find_split_maps
from .survey import SURVEY_SCHEMA, check_survey_config, recorded_config, with_survey

__all__ = ["ILC_SCHEMA", "ILCResult", "load_ilc_config", "compute_ilc", "run_ilc", "load_ilc"]


ILC_SCHEMA = {
    "channels": Field(list, default=None, nullable=True, doc="channels to combine (default: all)"),
    "instrument": Field(str, default="act_dr6_like",
                        doc="preset for band centres/beams missing from the FITS headers"),
    "band_centers_ghz": Field(dict, default={}, doc="per-channel band-centre overrides (GHz)"),
    "beams_fwhm_arcmin": Field(dict, default={}, doc="per-channel Gaussian beam overrides"),
    "lmax": positive(float, default=6000.0),
    "beam_floor": Field(float, default=1e-3, check=lambda v: 0 < v < 1, why="must be in (0, 1)"),
    "regularization": at_least(0, float, default=1e-9),
    "weights_from": Field(str, default="coadd", choices=("coadd", "split")),
    "variants": Field(list, default=list(VARIANTS)),
    "smoothing": {
        "window": Field(int, default=301, check=lambda v: v >= 5 and v % 2 == 1,
                        why="must be an odd integer ≥ 5"),
        "order": Field(int, default=2, check=lambda v: 0 <= v <= 4, why="must be 0..4"),
    },
    "cib": {
        "beta": Field(float, default=1.2),
        "t_k": positive(float, default=24.0),
        "ref_ghz": positive(float, default=353.0),
    },
    "geometry": {
        "kind": Field(str, default="header", choices=("header", "flat", "car"),
                      doc="backend of the maps: their FITS card KSZBACK (header), or forced"),
    },
    "fourier_mask": {
        "enabled": Field(bool, default=True),
        "lx_cut": at_least(0, float, default=90.0),
        "ly_cut": at_least(0, float, default=50.0),
    },
    "survey": SURVEY_SCHEMA,
}


def _channel_meta(cfg, split_set):
    try:
        preset = {c.name: c for c in get_instrument(cfg.instrument).channels}
    except (KeyError, ValueError) as exc:
        raise ValueError(f"config key instrument: unknown preset {cfg.instrument!r}") from exc
    for key in ("band_centers_ghz", "beams_fwhm_arcmin"):
        unknown = sorted(set(getattr(cfg, key)) - set(split_set.channels))
        if unknown:
            raise ValueError(f"config key {key} names channel(s) {unknown} not among the maps")
    nell = int(cfg.lmax) + 2
    channels = []
    for name in split_set.channels:
        header = split_set.headers[name]
        pre = preset.get(name)
        freq = cfg.band_centers_ghz.get(name, header.get("FREQ", getattr(pre, "freq_ghz", None)))
        fwhm = cfg.beams_fwhm_arcmin.get(name, header.get("FWHM", getattr(pre, "fwhm_arcmin", None)))
        beam = split_set.beam(name, nell + 1) if hasattr(split_set, "beam") else None  # survey.beam_files
        if freq is None or (fwhm is None and beam is None):
            raise ValueError(
                f"channel {name}: no band centre/beam in its FITS header, the preset "
                f"{cfg.instrument!r} or config keys band_centers_ghz / beams_fwhm_arcmin"
            )
        freq = float(freq)
        if not (np.isfinite(freq) and freq > 0):
            raise ValueError(f"channel {name}: band centre must be > 0 GHz, got {freq}")
        shared = bool(getattr(pre, "shared_splits", False))
        beam = gaussian_beam(float(fwhm), nell) if beam is None else beam
        channels.append(ILCChannel(name, freq, beam, shared))
    return channels


def _split_harms(split_set, channels, k, mask, geometry, map_filter=None):
    """Masked (beam-convolved) harmonic maps of split ``k`` of every channel (``map_filter``:
    a map → map operation applied to the masked map first)."""
    op = (lambda x: x) if map_filter is None else map_filter
    return [geometry.map2harm(op(split_set.read(ch.name, k) * mask)) for ch in channels]


@dataclass
class ILCResult:
    """The ILC of a set of split maps, in memory.

    ``channels``: :class:`~.ilc.ILCChannel` list; ``ilc``: the :class:`~.ilc.HarmonicILC`;
    ``weights``: ``{variant: (n_channels, n_ell)}``; ``spectra``: what
    ``ilc_spectra.npz`` holds (``ell``, ``channels``, ``cov_coadd``, ``cov_split``,
    ``noise_split`` and per variant ``cl_tot_*``, ``cl_tot_split_*``, ``noise_split_*``);
    ``maps``: ``{variant: [ILC map of split k]}`` (real, μK_CMB; empty when the maps were
    not kept); ``w2``: the mask's w2; ``mask``: the mask the splits were multiplied by;
    ``cfg``: the validated config object (:func:`load_ilc_config`).
    """

    cfg: object
    geometry: object
    channels: list
    n_splits: int
    w2: float
    mask: np.ndarray
    ilc: HarmonicILC
    weights: dict
    spectra: dict
    maps: dict = field(default_factory=dict)

    def split_maps(self, split_set, k: int) -> dict:
        """``{variant: ILC map}`` of split ``k`` (beam-deconvolved, masked, band-limited)."""
        g, cfg = self.geometry, self.cfg
        harms = [deconvolve(g, h, c.beam, cfg.beam_floor, cfg.lmax)
                 for c, h in zip(self.channels, _split_harms(split_set, self.channels, k,
                                                              self.mask, g))]
        return {v: g.harm2map(self.ilc.combine_deconvolved(g, harms, v))
                for v in cfg.variants}

    def channel_filters(self, variant: str, geometry=None) -> list:
        """Per channel the 2D filter F_i(l) = w_i(ℓ)/B_i(ℓ) (0 where B_i < ``beam_floor`` or
        |l| > ``lmax``), so that the ILC of masked channel maps T_i is Σ_i F_i FFT(mask·T_i)
        (what :meth:`split_maps` computes, up to round-off); built once per variant.
        ``geometry``: on that harmonic grid instead (e.g. a CAR grid of lower band-limit;
        not cached)."""
        cache = {} if geometry is not None else self.__dict__.setdefault("_filters", {})
        if variant not in cache:
            g, cfg = self.geometry if geometry is None else geometry, self.cfg
            w = self.ilc.weights(variant)
            out = []
            for i, c in enumerate(self.channels):
                b = g.spectrum_on_grid(c.beam)
                ok = (b >= cfg.beam_floor) & (g.lmap <= cfg.lmax)
                f = np.zeros(g.hshape)
                f[ok] = g.spectrum_on_grid(w[i])[ok] / b[ok]
                out.append(f)
            cache[variant] = out
        return cache[variant]

    def combine_maps(self, maps: dict, variants=None) -> dict:
        """``{variant: ILC map}`` of one set of real beam-convolved channel maps
        (``maps[channel]``, unmasked; every ILC channel): :meth:`split_maps` for arrays, with
        the per-channel filters of :meth:`channel_filters` (cheaper when applied to many map
        sets, e.g. the foreground components of one sky)."""
        g = self.geometry
        variants = self.cfg.variants if variants is None else list(variants)
        harms = [g.map2harm(maps[c.name] * self.mask) for c in self.channels]
        out = {}
        for v in variants:
            acc = np.zeros(g.hshape, complex)
            for f, h in zip(self.channel_filters(v), harms):
                acc += f * h
            out[v] = g.harm2map(acc)
        return out


def load_ilc_config(config=None):
    """Validate an ILC config (mapping, config object or ``None`` = defaults) against
    :data:`ILC_SCHEMA`: a frozen object read by attribute (``cfg.smoothing.window``;
    :func:`~ksztri_infer.config.as_dict` gives the mapping back)."""
    cfg = validate_config(config, ILC_SCHEMA, "ILCConfig")
    check_survey_config(cfg.survey)  # survey.* (templates, paths, channel names): one line naming the key
    unknown = [v for v in cfg.variants if v not in VARIANTS]
    if unknown or not cfg.variants:
        raise ConfigError(f"config key variants: unknown {unknown}; choose from {list(VARIANTS)}")
    for key, lowest in (("band_centers_ghz", None), ("beams_fwhm_arcmin", 0.0)):
        for name, v in getattr(cfg, key).items():
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
            if not ok or (v <= 0 if lowest is None else v < lowest):
                raise ConfigError(f"config key {key}.{name} must be a number "
                                  f"{'> 0' if lowest is None else '≥ 0'}, got {v!r}")
    return cfg


def compute_ilc(split_set, config: dict | None = None, keep_maps: bool = True,
                progress: bool = False) -> ILCResult:
    """Harmonic ILC of ``split_set`` (a :class:`~.splitmaps.SplitMapSet` or
    :class:`~.splitmaps.ArraySplitMaps`), in memory: spectra, weights and, with
    ``keep_maps``, every variant's ILC map of every split. Nothing is written.
    """
    cfg = load_ilc_config(config)
    if cfg.channels is not None:
        missing = [c for c in cfg.channels if c not in split_set.channels]
        if missing:
            raise ValueError(f"channel(s) {missing} not found; found {sorted(split_set.channels)}")
        if hasattr(split_set, "select"):
            split_set = split_set.select(cfg.channels)
    split_set = with_survey(split_set, cfg.survey)  # the split set itself without survey keys
    geometry = band_limited(split_set.geometry, cfg.lmax)  # CAR: alms to lmax; flat: itself
    if cfg.lmax > geometry.nyquist:
        raise ValueError(f"config key lmax = {cfg.lmax} exceeds the maps' Nyquist {geometry.nyquist:.0f}")
    channels = _channel_meta(cfg, split_set)
    for v in cfg.variants:
        if len(channels) < 1 + len(VARIANTS[v]):
            raise ConfigError(f"config key variants: {v} needs at least {1 + len(VARIANTS[v])} channels, "
                              f"the maps give {len(channels)} ({', '.join(c.name for c in channels)})")
    mask = split_set.mask()
    w2 = geometry.wn(mask, 2)
    if w2 <= 0:
        raise ValueError("the mask is zero everywhere")
    mode_mask, map_filter, kept = _spectra_modes(geometry, cfg.fourier_mask, cfg.lmax)
    m, sm = split_set.n_splits, cfg.smoothing
    spec = dict(lmax=cfg.lmax, w2=w2, mode_mask=mode_mask, window=sm.window, order=sm.order,
                kept_fraction=kept)

    from tqdm import tqdm

    bar = tqdm(total=(2 if keep_maps else 1) * m, desc="ilc", unit="split", disable=not progress)
    try:
        # pass 1: spectra (streaming over splits)
        coadd, cov_split, coadd_ivar = coadd_pass(split_set, channels, mask, geometry, map_filter, spec, bar)
        _require_power(split_set, channels, coadd, geometry, cfg.lmax)
        cov_coadd = measure_cross_spectra(geometry, coadd, **spec)
        del coadd
        beams = [c.beam for c in channels]
        cov_split = deconvolve_spectra(cov_split, beams, cfg.beam_floor)
        cov_coadd = deconvolve_spectra(cov_coadd, beams, cfg.beam_floor)
        if m > 1:
            cov_cross = (m * cov_coadd - cov_split) / (m - 1)
            noise_split = cov_split - cov_cross
        else:
            noise_split = np.zeros_like(cov_split)
        if coadd_ivar is not None:  # survey.ivar: the inverse-variance weighted coadds' spectra
            cov_coadd = deconvolve_spectra(measure_cross_spectra(geometry, coadd_ivar, **spec), beams,
                                           cfg.beam_floor)

        ilc = _harmonic_ilc(cfg, channels, cov_coadd if cfg.weights_from == "coadd" else cov_split)
        weights = {v: ilc.weights(v) for v in cfg.variants}  # errors (singular C) here
        spectra = {"ell": ilc.ell, "channels": np.array([c.name for c in channels]),
                   "cov_coadd": cov_coadd, "cov_split": cov_split, "noise_split": noise_split}
        for v in cfg.variants:
            spectra[f"cl_tot_{v}"] = ilc.combine_spectra(v, cov_coadd)
            spectra[f"cl_tot_split_{v}"] = ilc.combine_spectra(v, cov_split)
            spectra[f"noise_split_{v}"] = ilc.combine_spectra(v, noise_split)
        result = ILCResult(cfg, geometry, channels, m, w2, mask, ilc, weights, spectra)
        if keep_maps:
            # pass 2: ILC maps per split
            result.maps.update({v: [] for v in cfg.variants})
            for k in range(m):
                for v, mp in result.split_maps(split_set, k).items():
                    result.maps[v].append(mp)
                bar.update(1)
    finally:
        bar.close()
    return result


def _spectra_modes(geometry, fm, lmax):
    """``(mode_mask, map_filter, kept_fraction)`` for the spectra: the Fourier-mode mask's
    modes (flat: ``(mask, None, None)``); on the sphere, where that mask is a map operation
    and no set of alms, the masked maps filtered by ``apply_fourier_mask`` and each ℓ's
    power divided by the fraction of modes it keeps (``docs/sphere.md``,
    "ILC on the sphere"). The ILC maps themselves are not mode-masked on either backend."""
    if not fm.enabled:
        return None, None, None
    if geometry.kernel_form != "casimir":
        return geometry.fourier_mask(fm.lx_cut, fm.ly_cut), None, None
    return (None, lambda m: geometry.apply_fourier_mask(m, fm.lx_cut, fm.ly_cut),
            fourier_kept_fraction(np.arange(int(lmax) + 2), fm.lx_cut, fm.ly_cut))


def _require_power(split_set, channels, coadd, geometry, lmax) -> None:
    """Every channel's masked coadd has power at 0 < ℓ ≤ ``lmax`` (``docs/preprocess.md``,
    "Split maps": empty maps carry no information for the ILC)."""
    kept = (geometry.lmap > 0) & (geometry.lmap <= lmax)
    for c, h in zip(channels, coadd):
        require_power(split_set, c.name, h, kept, f"at 0 < ℓ ≤ lmax = {lmax:g} inside the mask")


def load_ilc(ilc_dir, maps_dir=None, variants=None) -> ILCResult:
    """The ILC a ``ksztri ilc`` folder describes, without its maps: an :class:`ILCResult`
    whose :meth:`~ILCResult.split_maps` applies that run's weights to other maps.

    The weights are rebuilt from the stored coadd covariance (``ilc_spectra.npz``), the
    config (``ilc.json``) and the channels of the maps it combined (``maps_dir``: default
    the folder ``ilc.json`` names; their FITS cards, as :func:`compute_ilc` read them), and
    checked against ``ilc_weights.npz``. ``variants``: the variants to keep (default all).
    """
    ilc_dir = Path(ilc_dir)
    path = ilc_dir / "ilc.json"
    if not path.is_file():
        raise ValueError(f"{ilc_dir} is not a ksztri ilc output (no ilc.json)")
    info = read_json(path, "ILC record", keys=("config", "maps_dir"))
    try:
        cfg = load_ilc_config(info["config"])
    except ConfigError as exc:
        raise InputError(f"ILC record {path}: its config: {exc}") from exc
    if variants is not None:
        missing = [v for v in variants if v not in cfg.variants]
        if missing:
            raise ValueError(f"{ilc_dir} has no ILC variant(s) {missing}; it has {list(cfg.variants)}")
        cfg = dataclasses.replace(cfg, variants=tuple(variants))
    split_set = with_survey(find_split_maps(maps_dir if maps_dir is not None else info["maps_dir"],
                                            cfg.channels, cfg.geometry.kind, cfg.lmax), cfg.survey)
    channels = _channel_meta(cfg, split_set)
    names = [c.name for c in channels]
    cov_key = "cov_coadd" if cfg.weights_from == "coadd" else "cov_split"
    spectra = load_npz(ilc_dir / "ilc_spectra.npz", "ILC spectra", keys=("channels", "ell", cov_key))
    if [str(c) for c in spectra["channels"]] != names:
        raise ValueError(f"{ilc_dir}: its channels {[str(c) for c in spectra['channels']]} are not "
                         f"those of the maps {names}")
    cov = require_finite(spectra[cov_key], f"ILC spectra {ilc_dir / 'ilc_spectra.npz'}: {cov_key}")
    nell = int(cfg.lmax) + 1
    if cov.ndim != 3 or cov.shape[:2] != (len(names), len(names)) or cov.shape[2] < nell:
        raise InputError(f"ILC spectra {ilc_dir / 'ilc_spectra.npz'}: {cov_key} has shape {cov.shape}, "
                         f"expected ({len(names)}, {len(names)}, ≥ {nell})")
    ilc = _harmonic_ilc(cfg, channels, spectra[cov_key])
    weights = {v: ilc.weights(v) for v in cfg.variants}
    stored_all = load_npz(ilc_dir / "ilc_weights.npz", "ILC weights",
                          keys=tuple(f"weights_{v}" for v in cfg.variants))
    for v, w in weights.items():
        stored = stored_all[f"weights_{v}"]
        if stored.shape != w.shape or not np.allclose(w, stored, rtol=1e-9, atol=1e-12):
            raise ValueError(f"{ilc_dir}: the weights rebuilt from ilc_spectra.npz differ from "
                             f"ilc_weights.npz ({v})")
    mask = split_set.mask()
    geometry = band_limited(split_set.geometry, cfg.lmax)
    return ILCResult(cfg, geometry, channels, split_set.n_splits, geometry.wn(mask, 2),
                     mask, ilc, weights, spectra)


def _harmonic_ilc(cfg, channels, cov) -> HarmonicILC:
    """The :class:`~.ilc.HarmonicILC` of validated config ``cfg`` with covariance ``cov``."""
    return HarmonicILC(channels, cov, cfg.lmax, cfg.beam_floor, cfg.cib.beta, cfg.cib.t_k,
                       cfg.cib.ref_ghz, cfg.regularization)


def run_ilc(maps_dir, out_dir, config: dict | None = None, plots: bool = False,
            progress: bool = False) -> dict:
    """Harmonic ILC of ``maps_dir`` (see module doc); writes everything under ``out_dir``.

    Returns a dict: ``summary`` (what ilc.json holds), ``weights``, ``spectra``, ``ilc``.

    Validates, computes the spectra and weights in memory (:func:`compute_ilc`), then
    writes the ILC maps split by split into an :class:`~ksztri_infer.flatsky.io.atomic_dir`,
    so a failed run leaves no partial output. ``progress`` shows a tqdm bar over the two
    passes through the splits.
    """
    cfg = load_ilc_config(config)
    split_set = with_survey(find_split_maps(maps_dir, cfg.channels, cfg.geometry.kind, cfg.lmax),
                            cfg.survey)
    res = compute_ilc(split_set, cfg, keep_maps=False, progress=progress)
    weights, spectra, ilc, channels, m = res.weights, res.spectra, res.ilc, res.channels, res.n_splits
    geometry = res.geometry
    cards, wcs = output_cards(geometry)  # CAR: KSZBACK = 'car' and its WCS; flat: as before
    from tqdm import tqdm

    with atomic_dir(out_dir) as tmp, tqdm(total=m, desc="ilc maps", unit="split",
                                          disable=not progress) as bar:
        files, ivar_files = [], []
        # pass 2: ILC maps per split, written as they are made
        for k in range(m):
            for v, mp in res.split_maps(split_set, k).items():
                rel = f"{v}/ilc_split{k}.fits"
                write_map(tmp / rel, mp, geometry, wcs=wcs,
                          header_cards={"ILCVAR": v, "SPLIT": k, "LMAX": cfg.lmax, **cards})
                files.append(rel)
            for v, iv in (ilc_ivar_maps(res, split_set, k) if cfg.survey.ivar else {}).items():
                rel = f"{v}/ivar_split{k}.fits"  # the ILC map's ivar (measure's inhomogeneous noise)
                write_map(tmp / rel, iv, geometry, wcs=wcs, unit="1/uK^2",
                          header_cards={"ILCVAR": v, "SPLIT": k, "LMAX": cfg.lmax, **cards})
                ivar_files.append(rel)
            bar.update(1)
        np.savez(tmp / "ilc_weights.npz", ell=ilc.ell, channels=np.array([c.name for c in channels]),
                 freqs_ghz=ilc.freqs, **{f"weights_{v}": w for v, w in weights.items()})
        np.savez(tmp / "ilc_spectra.npz", **spectra)
        if (split_set.root / "mask.fits").is_file():
            shutil.copyfile(split_set.root / "mask.fits", tmp / "mask.fits")
        summary = {
            "version": __version__,
            "config": recorded_config(cfg),
            "maps_dir": str(Path(maps_dir)),
            "channels": [{"name": c.name, "freq_ghz": c.freq_ghz} for c in channels],
            "n_splits": m,
            "w2": res.w2,
            "variants": list(cfg.variants),
            "maps": files,
            "products": ["ilc_weights.npz", "ilc_spectra.npz"],
        }
        if ivar_files:
            summary["ivar_maps"] = ivar_files
        if plots:
            summary["plots"] = ilc_plots(tmp, ilc, weights, spectra, channels)
        write_json(tmp / "ilc.json", summary)
    return {"summary": summary, "weights": weights, "spectra": spectra, "ilc": ilc}
