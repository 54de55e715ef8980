"""Residual foreground maps of one simulated sky, after the data's own cleaning.

``docs/foregrounds.md``, "The residual map". For sky ``seed`` of the built-in simulator:

1. the full sky (CMB, noise, every foreground) goes through source and cluster finding
   exactly as data would (:func:`~ksztri_infer.preprocess.find_sources`, S/N > 4 sources,
   S/N > 5 clusters, detections only inside the mask), the models are subtracted, and the
   harmonic ILC weights are computed from the cleaned maps;
2. the residual foreground map of ILC variant v is

       r_v = ILC_w[cleaned full sky] − ILC_w[same-seed sky without foregrounds]
           = ILC_w[ B * (Σ_c fg_c) − M ]

   with the *same* weights w (those of the full sky) and M the models subtracted from the
   full sky. The no-foreground sky gets no subtraction: the models found on the full sky
   (including what they absorbed of CMB and noise around a detection) are part of the
   contamination the measurement sees. The CMB, the patchy kSZ and the noise are the same
   draws in both skies (named random streams) and cancel exactly, so r_v is noise-free and
   identical in every split;
3. per component c (tSZ, radio, dusty, clustered CIB, late-time kSZ), r_{v,c} =
   ILC_w[B * fg_c − M_c], with the cluster models attributed to tSZ and each point-source
   model split between radio and dusty in proportion to the two populations' beamed
   (positive) truth maps at the detection; models of detections without a radio or dusty
   counterpart are ``unattributed``. Σ_c r_{v,c} = r_v exactly.

Holes (``sources.holes``, on by default): the cleaned full sky is inpainted as data would
be (its ILC weights are those of the inpainted maps), and the no-foreground sky is taken
as inpainted by the *same* constrained-realisation operator — the full sky's split-mean
inpainter of each channel, the same draws, the same hole order. The draws then cancel and
the residual inside a hole is the conditional mean of the residual on the hole's ring,
``r_H = C_HK C_KK⁻¹ r_K`` (:meth:`~ksztri_infer.preprocess.ConstrainedInpainter.fill` with
no generator), a linear operator applied to every component alike, so Σ_c r_{v,c} = r_v
still holds (``docs/foregrounds.md``, "Holes").

:class:`WrittenSky`: the same residual for a sky that was simulated *and processed* on
disk (``ksztri simulate`` → ``ksztri sources`` → ``ksztri ilc`` folders, as the demo
makes them): its foregrounds are redrawn from the simulator config and seed in
``truth.json`` (named streams: the same numbers as the written maps), the models are
those the sources run subtracted (rebuilt from its catalogues) and the weights those of
the ILC run, so nothing is searched for or fitted again.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import as_dict
from ..preprocess import ArraySplitMaps, compute_ilc, find_sources
from ..preprocess.map_files import read_json
from ..preprocess.sources import beam_grid, point_source_model_harm
from ..readers import InputError
from ..seds import uk_per_jy_sr

__all__ = ["FOREGROUNDS", "COMPONENT_NAMES", "Residuals", "ForegroundSky", "SubtractedModels", "HoleFill",
           "ResidualBuilder", "WrittenSky", "residual_maps", "sky_components"]

#: foreground components of the simulator, in report order
FOREGROUNDS = ("tsz", "radio", "dusty", "cib_clustered", "late_ksz")
#: what a :class:`Residuals` holds: the components, the unattributed models, the total
COMPONENT_NAMES = (*FOREGROUNDS, "unattributed", "total")
#: the parts that add up to the total
_PARTS = (*FOREGROUNDS, "unattributed")


def sky_components(sim) -> tuple:
    """The :data:`COMPONENT_NAMES` a simulator's residuals have (its enabled foregrounds,
    the unattributed models and the total), in report order."""
    on = [f for f in FOREGROUNDS if sim.enabled(f)]
    return tuple(c for c in COMPONENT_NAMES if c in (*on, "unattributed", "total"))


@dataclass
class Residuals:
    """Residual ILC maps of one sky: ``maps[component][variant]`` (real, μK_CMB, masked,
    beam-deconvolved); ``cl_tot[variant]`` the full sky's filter power (coadd ILC power);
    ``info``: detections and the numbers drawn."""

    seed: int
    geometry: object
    mask: np.ndarray
    maps: dict
    cl_tot: dict
    weights: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    catalogs: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ForegroundSky:
    """One sky's foregrounds, channel by channel: ``foregrounds(channel)`` returns the
    unbeamed harmonic map of each component at that simulator channel (called once per
    channel, so that at most one channel's maps are held); ``beams[name]`` the channel's
    ℓ-indexed beam; ``info`` and ``catalogs`` are recorded with its :class:`Residuals`."""

    seed: int
    geometry: object
    channels: tuple
    beams: dict
    foregrounds: Callable
    info: dict
    catalogs: dict


@dataclass(frozen=True)
class SubtractedModels:
    """The models the sky's cleaning subtracted, per channel: ``point_sources``
    (Detections, fluxes in Jy) with the ``specs`` ``{freq_ghz, fwhm_arcmin}`` they were
    made with, and the harmonic cluster models ``clusters`` (attributed to tSZ)."""

    specs: dict
    point_sources: dict
    clusters: dict
    holes: HoleFill | None = None


@dataclass(frozen=True)
class HoleFill:
    """The holes of an inpainted sky: centres ``iy``, ``ix`` (pixels) and per channel the
    split-mean inpainter that filled them (module doc)."""

    iy: np.ndarray
    ix: np.ndarray
    inpainters: dict

    def apply(self, channel: str, m: np.ndarray) -> np.ndarray:
        """``m`` (real map of ``channel``) with its holes set to the conditional mean of
        their rings (a copy; ``m`` itself when the channel has no inpainter)."""
        inp = self.inpainters.get(channel)
        return m if inp is None else inp.fill(m, self.iy, self.ix, None)


def _plain_info(seed: int, drawn: dict) -> dict:
    return {"seed": int(seed), **{k: int(v) if isinstance(v, (int, np.integer)) else v
                                  for k, v in drawn.items()}}


class ResidualBuilder:
    """Residual maps (module doc) for a simulator, a sources config and an ILC config.

    ``subtract=False`` skips source and cluster finding (then r_v = ILC_w[B * fg]).
    Call it (or :meth:`residuals`) with a seed for that sky's :class:`Residuals`.
    """

    def __init__(self, simulator, sources_cfg: dict | None, ilc_cfg: dict | None, variants,
                 subtract: bool = True, detect_in_mask: bool = False):
        self.sim = simulator
        self.sources_cfg = dict(sources_cfg or {})
        self.variants = list(dict.fromkeys(variants))
        self.ilc_cfg = {**dict(ilc_cfg or {}), "variants": self.variants}
        _check_configs(self.sources_cfg, self.ilc_cfg)
        self.subtract = bool(subtract)
        self.mask = simulator.mask()
        #: where detections are allowed (pixels with window ≥ ``filter.mask_min``): the
        #: mask when ``detect_in_mask``, else everywhere on the periodic patch
        self.mask_detect = self.mask if detect_in_mask else None

    def residuals(self, seed: int) -> Residuals:
        return self(seed)

    def __reduce__(self):
        """Pickled as its configs (a simulator's validated config is not picklable), so a
        worker process rebuilds the same builder."""
        return (_rebuild_builder, (as_dict(self.sim.cfg), self.sources_cfg, self.ilc_cfg, self.variants,
                                   self.subtract, self.mask_detect is not None))

    def __call__(self, seed: int) -> Residuals:
        r = self.sim.draw(seed, keep_components=True)
        g, chans = r.geometry, r.channels
        freqs = {c.name: c.freq_ghz for c in chans}
        fwhm = {c.name: c.fwhm_arcmin for c in chans}
        splits = ArraySplitMaps.from_realization(r, self.mask)
        info = _plain_info(seed, r.fields.info)
        cleaned, models = self._clean(splits, g, chans, info)
        ilc = compute_ilc(ArraySplitMaps(g, cleaned, freqs, fwhm, self.mask), self.ilc_cfg,
                          keep_maps=False)
        del cleaned
        sky = ForegroundSky(int(seed), g, tuple(chans), {c.name: self.sim.beam(c) for c in chans},
                            lambda ch: r.channel_components[ch.name], info, r.catalog)
        return residual_maps(sky, models, ilc, self.variants)

    def _clean(self, splits, g, chans, info: dict):
        """The cleaned split maps and the models subtracted (point sources and clusters
        apart); the detections' numbers go into ``info``."""
        names = [c.name for c in chans]
        specs = {c.name: {"freq_ghz": c.freq_ghz, "fwhm_arcmin": c.fwhm_arcmin} for c in chans}
        models_pt = {c: np.zeros(g.hshape, complex) for c in names}
        models_cl = {c: np.zeros(g.hshape, complex) for c in names}
        dets = {}
        if not self.subtract:
            cleaned = {c: [splits.read(c, k) for k in range(splits.n_splits)] for c in names}
            return cleaned, SubtractedModels(specs, dets, models_cl)
        res = find_sources(splits, self.sources_cfg, window=self.mask_detect)
        cleaned, inpainters = {}, {}
        for c in res.channels:
            cleaned[c], inp = res.cleaned_and_inpainter(splits, c)
            if inp is not None:
                inpainters[c] = inp
        holes = HoleFill(*res.holes, inpainters) if inpainters else None
        for c in names:
            if c in res.point_sources:
                det = res.point_sources[c]
                dets[c] = det
                models_pt[c] = point_source_model_harm(g, det, beam_grid(g, specs[c]["fwhm_arcmin"]),
                                                       float(uk_per_jy_sr(specs[c]["freq_ghz"])))
            models_cl[c] = res.models[c] - models_pt[c]
        info["n_point_sources"] = dict(res.summary["n_point_sources"])
        info["n_clusters_found"] = int(res.summary["n_clusters"])
        info["sigma_mjy"] = {c: float(v) for c, v in res.sigma_mjy.items()}
        info["snr_min"] = float(res.cfg.sources.snr_min)
        info["n_holes"] = int(res.summary["n_holes"])
        return cleaned, SubtractedModels(specs, dets, models_cl, holes)


def _rebuild_builder(sky_cfg, sources_cfg, ilc_cfg, variants, subtract, detect_in_mask):
    from ..sky import SkySimulator

    return ResidualBuilder(SkySimulator(sky_cfg), sources_cfg, ilc_cfg, variants, subtract, detect_in_mask)


def _check_configs(sources_cfg: dict, ilc_cfg: dict) -> None:
    """The ``sources`` and ``ilc`` configs of a template, validated before any sky is drawn
    (each error names its section)."""
    from ..config import ConfigError
    from ..preprocess import load_ilc_config, load_sources_config

    for section, load, c in (("sources", load_sources_config, sources_cfg),
                             ("ilc", load_ilc_config, ilc_cfg)):
        try:
            load(c)
        except ConfigError as exc:
            raise ConfigError(f"config section {section}: {exc}") from exc


class WrittenSky:
    """The residual maps of one written, processed simulated sky (module doc).

    ``sky_dir``: a ``ksztri simulate`` folder (``truth.json``: the full simulator config
    and the seed); ``sources_dir``: the ``ksztri sources`` run on it (catalogues, summary,
    the cleaned maps' FITS cards and ``mask.fits``); ``ilc_dir``: the ``ksztri ilc`` run on
    that (weights rebuilt and checked, :func:`~ksztri_infer.preprocess.ilc_maps.load_ilc`).
    Call :meth:`residuals` for the :class:`Residuals` (seed = the sky's). On CAR maps the
    residual maps are band-limited to ``analysis_lmax`` (None: the simulator's ℓmax).
    """

    analysis_lmax = None

    def __init__(self, sky_dir, sources_dir, ilc_dir, variants):
        from ..preprocess.ilc_maps import load_ilc
        from ..preprocess.source_output import read_sources
        from ..sky import SkySimulator

        self.sky_dir, self.sources_dir, self.ilc_dir = Path(sky_dir), Path(sources_dir), Path(ilc_dir)
        folders = {"data.sky": self.sky_dir, "data.sources": self.sources_dir, "data.ilc": self.ilc_dir}
        for key, d in folders.items():
            if not d.is_dir():
                raise ValueError(f"config key {key}: folder {d} does not exist")
        path = self.sky_dir / "truth.json"
        if not path.is_file():
            raise ValueError(f"{sky_dir} is not a ksztri simulate output (no truth.json)")
        self.truth = read_json(path, "sky truth file", keys=("config", "seed"))
        seed = self.truth["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise InputError(f"sky truth file {path}: seed must be an integer ≥ 0, got {seed!r}")
        try:
            self.sim = SkySimulator(self.truth["config"])
        except ValueError as exc:  # ConfigError: the recorded simulator config
            raise InputError(f"sky truth file {path}: its config: {exc}") from exc
        self.seed = int(seed)
        self.variants = list(dict.fromkeys(variants))
        self.sources = read_sources(self.sources_dir)
        self.ilc = load_ilc(self.ilc_dir, maps_dir=self.sources_dir, variants=self.variants)
        self.mask = self.ilc.mask
        self._check_matches()

    def _check_matches(self) -> None:
        """The simulator's geometry and channels are those of the processed maps."""
        g, gi = self.sim.written_geometry(), self.ilc.geometry
        if g.shape != gi.shape or not g.same_grid(gi, rtol=1e-9):  # either backend's pixels
            raise ValueError(f"{self.sky_dir}: the simulator's geometry {g.shape} is not that of the "
                             f"maps of {self.sources_dir} {gi.shape}")
        names = set(self.sim.instrument.channel_names)
        extra = sorted(set(self.sources.specs) - names) + sorted(
            {c.name for c in self.ilc.channels} - names)
        if extra:
            raise ValueError(f"channel(s) {extra} of {self.sources_dir} / {self.ilc_dir} are not the "
                             f"simulator's {sorted(names)}")

    def residuals(self, seed: int | None = None) -> Residuals:
        """The residual maps of the written sky (its own models, its own ILC weights);
        ``seed`` is ignored (the sky's own). CAR: :mod:`.sphere_written`, to ``analysis_lmax``."""
        sim = self.sim
        if sim.written_geometry().kernel_form == "casimir":
            from .sphere_written import car_written_residuals

            return car_written_residuals(self, self.analysis_lmax)
        # only the foregrounds (the CMB, the patchy kSZ and the noise cancel from r), and
        # only their unbeamed harmonic maps per channel: the same named streams as the
        # written sky, without its (unused) total maps
        active = sim.active_components({"cmb": False, "patchy_ksz": False, "noise": False})
        fields = sim.draw_fields(self.seed, active, keep_parts=True)
        chans = tuple(sim.instrument.channels)

        def components(ch):  # one channel's unbeamed foregrounds, when residual_maps needs them
            parts = {}
            sim.channel_sky(fields, ch, parts, active)
            return {**fields.parts, **parts}

        info = _plain_info(self.seed, fields.info)
        want = self.truth.get("n_clusters")
        if want is not None and info.get("n_clusters", want) != want:
            raise ValueError(f"{self.sky_dir}: the redrawn sky has {info['n_clusters']} clusters, "
                             f"truth.json {want} (another simulator version?)")
        info.update(self._found_info())
        g = sim.written_geometry()
        s = self.sources
        sky = ForegroundSky(self.seed, g, chans, {ch.name: sim.beam(ch) for ch in chans}, components,
                            info, {})
        return residual_maps(sky, SubtractedModels(s.specs, s.point_sources, s.cluster_models_harm(g),
                                                   self._holes(g)), self.ilc, self.variants)

    def _holes(self, g) -> HoleFill | None:
        """The written run's holes (its catalogues and config) and per channel the inpainter
        it filled them with, rebuilt from the simulated maps less the models (None without
        holes)."""
        from ..preprocess import find_split_maps
        from ..preprocess.holes import hole_centres, hole_channels
        from ..preprocess.inpaint import mean_inpainter

        s, h = self.sources, self.sources.cfg.holes
        pts = {c: s.point_sources[c] for c in hole_channels(h, s.specs) if c in s.point_sources}
        iy, ix, _ = hole_centres(h, g, pts, s.clusters)
        if not iy.size:
            return None
        split_set = find_split_maps(self.sky_dir, lmax=g.lmax if g.kernel_form == "casimir" else None)
        models = s.models_harm(g)
        inps = {}
        for c in hole_channels(h, s.specs):
            mod = g.harm2map(models.pop(c))
            inps[c] = mean_inpainter(g, [split_set.read(c, k) - mod for k in range(split_set.n_splits)],
                                     h.radius_arcmin, h.context_arcmin, s.cfg.filter.smooth_window)
        return HoleFill(iy, ix, inps)

    def _found_info(self) -> dict:
        """What the written sources run found (its summary) and where the sky is."""
        summ = self.sources.summary
        return {"n_point_sources": {c: int(v) for c, v in summ["n_point_sources"].items()},
                "n_clusters_found": int(summ["n_clusters"]),
                "sigma_mjy": {c: float(v) for c, v in summ["point_source_sigma_mjy"].items()},
                "snr_min": float(self.sources.cfg.sources.snr_min),
                "written_sky": {"sky": str(self.sky_dir), "sources": str(self.sources_dir),
                                "ilc": str(self.ilc_dir)}}


def residual_maps(sky: ForegroundSky, models: SubtractedModels, ilc, variants) -> Residuals:
    """:class:`Residuals` of ``sky`` (its foregrounds per channel) for the subtracted
    ``models`` and the ILC ``ilc`` (an :class:`~ksztri_infer.preprocess.ILCResult`: its
    weights, filters and mask), module doc.

    Channel by channel, each component's residual map is masked, transformed and added
    to its ILC sums Σ_i F_i FFT(mask · r_i) (:meth:`~ksztri_infer.preprocess.ILCResult.
    channel_filters`), so at most one channel's maps are held."""
    g = sky.geometry
    variants = list(variants)
    cl_tot = {v: np.asarray(ilc.spectra[f"cl_tot_{v}"], float) for v in variants}
    acc = {c: {v: np.zeros(g.hshape, complex) for v in variants} for c in _PARTS}
    filters = {v: ilc.channel_filters(v) for v in variants}
    by_name = {ch.name: ch for ch in sky.channels}
    for i, ich in enumerate(ilc.channels):
        n = ich.name
        b2d = g.spectrum_on_grid(sky.beams[n])
        comps = sky.foregrounds(by_name[n])
        det = models.point_sources.get(n)
        attribute = det is not None and len(det) > 0
        # real beamed truth maps: radio and dusty where detections are attributed by them
        beamed = {c: g.harm2map(comps[c] * b2d) for c in ("radio", "dusty") if c in comps and attribute}
        mods = {"tsz": models.clusters.get(n)}
        if attribute:
            mods.update(_point_source_models(g, det, beamed, models.specs[n]))
        for c in _PARTS:
            mp = _component_map(g, c, comps, b2d, beamed, mods.get(c))
            if mp is None:
                continue  # nothing of c in this channel
            if models.holes is not None:
                mp = models.holes.apply(n, mp)
            h = g.map2harm(mp * ilc.mask)
            del mp
            for v in variants:
                acc[c][v] += filters[v][i] * h
        del comps
    maps = {c: {v: g.harm2map(acc[c].pop(v)) for v in variants} for c in _PARTS}
    maps["total"] = {v: sum(maps[c][v] for c in _PARTS) for v in variants}
    return Residuals(int(sky.seed), g, ilc.mask, maps, cl_tot,
                     {v: np.asarray(ilc.weights[v], float) for v in variants}, sky.info,
                     {} if sky.catalogs is None else sky.catalogs)


def _point_source_models(g, det, beamed: dict, spec: dict) -> dict:
    """One channel's point-source models (harmonic) split between ``radio``, ``dusty``
    and ``unattributed`` by the beamed truth maps at each detection (module doc)."""
    fr, fd = _attribution(det, beamed.get("radio"), beamed.get("dusty"))
    bg = beam_grid(g, spec["fwhm_arcmin"])
    u = float(uk_per_jy_sr(spec["freq_ghz"]))
    out = {}
    for name, frac in (("radio", fr), ("dusty", fd), ("unattributed", 1.0 - fr - fd)):
        m = np.zeros(g.hshape, complex)
        on = frac != 0  # only the detections with a share (the cost is ∝ their number)
        if np.any(on):
            m += point_source_model_harm(
                g, type(det)(det.iy[on], det.ix[on], det.amp[on] * frac[on], det.err[on],
                             det.snr[on], {}), bg, u)
        out[name] = m
    return out


def _component_map(g, c: str, comps: dict, b2d, beamed: dict, mod):
    """Residual real map of component ``c`` in one channel, B * fg_c − M_c (None when the
    channel has neither)."""
    has_model = mod is not None and np.any(mod != 0)
    if c in beamed:
        return beamed.pop(c) - g.harm2map(mod) if has_model else beamed.pop(c)
    if c in comps:
        return g.harm2map(comps[c] * b2d - mod if has_model else comps[c] * b2d)
    if has_model:
        return -g.harm2map(mod)
    return None


def _attribution(det, radio_map, dusty_map):
    """Fractions of each detection's flux given to radio and dusty sources: the two
    populations' positive beamed truth maps at the detection's pixel, normalised."""
    iy = np.clip(np.rint(det.iy).astype(int), 0, None)
    ix = np.clip(np.rint(det.ix).astype(int), 0, None)

    def at(m):
        if m is None:
            return np.zeros(iy.size)
        ny, nx = m.shape
        return np.clip(m[iy % ny, ix % nx], 0.0, None)

    vr, vd = at(radio_map), at(dusty_map)
    tot = vr + vd
    ok = tot > 0
    fr = np.where(ok, vr / np.where(ok, tot, 1.0), 0.0)
    fd = np.where(ok, vd / np.where(ok, tot, 1.0), 0.0)
    return fr, fd
