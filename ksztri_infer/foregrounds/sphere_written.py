"""The residual maps of a written, processed CAR sky: :class:`~.residuals.WrittenSky` on
the sphere (``docs/sphere.md``, "Foreground templates on the sphere").

The same residual as on the flat grid (``docs/foregrounds.md``, "The residual map"):
per channel and component r = B * fg − M (masked, holes filled as the data's were),
combined with the ILC run's weights. What differs on CAR:

* the models are the maps the ``sources`` run subtracted, rebuilt from its catalogues
  with its own tools (:func:`~ksztri_infer.preprocess.sphere_sources.point_source_model_map`,
  :func:`~ksztri_infer.preprocess.sphere_sources.cluster_model_maps`: the band-limited beam
  (× GNFW) profile of the great-circle distance, painted in pixel space on the run's
  geometry, alms to its ``filter.lmax``), so no SHT is needed for them;
* holes: the run's spherical caps (:func:`~ksztri_infer.preprocess.sphere_sources.
  hole_centres_car`) filled by the conditional mean of the split mean's
  :class:`~ksztri_infer.preprocess.sphere_inpaint.CarInpainter` (rebuilt from the
  simulated splits less the models, as the run built it);
* memory is streamed: the simulator draws its alms at its own ℓmax (one channel's
  components at a time), each component is synthesised to its beamed real map at once
  and its alms dropped; the masked residual map is analysed only to the analysis
  band-limit ``lmax`` (the template's lmax + L_max/2 + band), filtered by the channel's
  ILC filter there and synthesised, and the per-variant residual *maps* (a few pixels
  each) are accumulated — no alm array at the analysis band-limit outlives one
  (component, channel, variant) step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..seds import uk_per_jy_sr

__all__ = ["CarModels", "car_models", "car_written_residuals"]


class CarModels:
    """What a CAR ``sources`` run subtracted, rebuilt: the ``search`` (its
    :class:`~ksztri_infer.preprocess.sphere_sources.CarSearch`), the point sources
    (``sources.point_sources``, Jy) and per channel the cluster model map ``clusters[c]``
    (μK_CMB, zeros without clusters)."""

    def __init__(self, sources, search, clusters: dict):
        self.sources, self.search, self.clusters = sources, search, clusters

    def point_map(self, channel: str, det=None) -> np.ndarray:
        """The point-source model map (μK_CMB) of ``channel`` (``det``: a subset of its
        detections, default all of them)."""
        from ..preprocess.sphere_sources import point_source_model_map

        spec = self.sources.specs[channel]
        det = self.sources.point_sources.get(channel) if det is None else det
        out = np.zeros(self.search.geometry.shape)
        if det is None or not len(det):
            return out
        return point_source_model_map(self.search, det, spec["fwhm_arcmin"],
                                      float(uk_per_jy_sr(spec["freq_ghz"])), out=out)

    def total(self, channel: str) -> np.ndarray:
        """Everything subtracted from every split of ``channel`` (μK_CMB map)."""
        return self.point_map(channel) + self.clusters[channel]


def car_models(sources, sky_dir) -> tuple:
    """``(CarModels, split_set)`` of a CAR ``sources`` run (a
    :class:`~ksztri_infer.preprocess.source_output.WrittenSources`) on the simulated
    folder ``sky_dir``: the run's search rebuilt from its config (its ``filter`` settings,
    the alms to ``filter.lmax``, the window ``filter.mask_file`` or the folder's mask)."""
    from ..preprocess import find_split_maps
    from ..preprocess.map_files import read_map_file
    from ..preprocess.source_pipeline import filter_settings
    from ..preprocess.sphere_pipeline import analysis_window
    from ..preprocess.sphere_sources import car_search, cluster_model_maps

    cfg = sources.cfg
    f = cfg.filter
    split_set = find_split_maps(sky_dir, kind="header", lmax=f.lmax)
    window = None
    if f.mask_file is not None:
        mp = Path(f.mask_file)
        window = read_map_file(mp if mp.is_absolute() else Path(sky_dir) / mp, "filter.mask_file")[1]
    search = car_search(split_set.geometry, filter_settings(cfg),
                        analysis_window(split_set, window), f.mask_min)
    names = list(sources.specs)
    cl = sources.clusters
    if cl is None or not len(cl):
        clusters = {c: np.zeros(search.geometry.shape) for c in names}
    else:
        maps = cluster_model_maps(search, cl, [sources.specs[c]["freq_ghz"] for c in names],
                                  [sources.specs[c]["fwhm_arcmin"] for c in names])
        clusters = dict(zip(names, maps))
    return CarModels(sources, search, clusters), split_set


def car_holes(models: CarModels, split_set):
    """The run's holes and per hole channel the split mean's inpainter (a
    :class:`~.residuals.HoleFill`; None without holes)."""
    from ..preprocess.holes import hole_channels
    from ..preprocess.sphere_inpaint import car_inpainter
    from ..preprocess.sphere_sources import hole_centres_car
    from .residuals import HoleFill

    s, h = models.sources, models.sources.cfg.holes
    pts = {c: s.point_sources[c] for c in hole_channels(h, s.specs) if c in s.point_sources}
    iy, ix, _ = hole_centres_car(h, models.search, pts, s.clusters)
    if not iy.size:
        return None
    inps = {}
    for c in hole_channels(h, s.specs):
        mod = models.total(c)
        mean = np.mean([split_set.read(c, k) - mod for k in range(split_set.n_splits)], axis=0)
        inps[c] = car_inpainter(models.search, mean, h.radius_arcmin, h.context_arcmin)
    return HoleFill(iy, ix, inps)


def _channel_residuals(g, comps: dict, b2d, models: CarModels, channel: str) -> dict:
    """One channel's residual real maps per part (μK, unmasked): B * fg_c − M_c, the
    point-source models split between radio, dusty and unattributed by the beamed truth
    maps at each detection (``docs/foregrounds.md``); each component's alms are released
    from ``comps`` as soon as its map is made."""
    from .residuals import _attribution

    beamed = {c: g.harm2map(comps.pop(c) * b2d) for c in list(comps)}
    det = models.sources.point_sources.get(channel)
    out = dict(beamed)
    if "tsz" in out or np.any(models.clusters[channel] != 0):
        out["tsz"] = out.get("tsz", 0.0) - models.clusters[channel]
    if det is not None and len(det):
        fr, fd = _attribution(det, beamed.get("radio"), beamed.get("dusty"))
        for name, frac in (("radio", fr), ("dusty", fd), ("unattributed", 1.0 - fr - fd)):
            on = frac != 0
            if np.any(on):
                sub = type(det)(det.iy[on], det.ix[on], det.amp[on] * frac[on], det.err[on],
                                det.snr[on], {})
                out[name] = out.get(name, 0.0) - models.point_map(channel, sub)
    return out


def car_written_residuals(written, lmax: int | None = None):
    """The :class:`~.residuals.Residuals` of a CAR :class:`~.residuals.WrittenSky`
    (module doc), band-limited to ``lmax`` (None: the simulator's ℓmax)."""
    from ..maps_backend import band_limited
    from .residuals import _PARTS, Residuals, _plain_info

    sim, ilc, variants = written.sim, written.ilc, written.variants
    g = sim.written_geometry()
    ga = band_limited(g, g.lmax if lmax is None else lmax)
    models, split_set = car_models(written.sources, written.sky_dir)
    holes = car_holes(models, split_set) if written.sources.cfg.holes.enabled else None
    active = sim.active_components({"cmb": False, "patchy_ksz": False, "noise": False})
    fields = sim.draw_fields(written.seed, active, keep_parts=True)
    info = _plain_info(written.seed, fields.info)
    want = written.truth.get("n_clusters")
    if want is not None and info.get("n_clusters", want) != want:
        raise ValueError(f"{written.sky_dir}: the redrawn sky has {info['n_clusters']} clusters, "
                         f"truth.json {want} (another simulator version?)")
    info.update(written._found_info())
    by_name = {ch.name: ch for ch in sim.instrument.channels}
    acc = {c: {v: np.zeros(g.shape) for v in variants} for c in _PARTS}
    filters = {v: ilc.channel_filters(v, geometry=ga) for v in variants}  # at ga's band-limit
    for i, ich in enumerate(ilc.channels):
        n = ich.name
        parts = {}
        sim.channel_sky(fields, by_name[n], parts, active)
        comps = {**fields.parts, **parts}
        del parts
        res = _channel_residuals(g, comps, g.spectrum_on_grid(sim.beam(by_name[n])), models, n)
        for c in _PARTS:
            mp = res.pop(c, None)
            if mp is None:
                continue
            if holes is not None:
                mp = holes.apply(n, mp)
            h = ga.map2harm(mp * ilc.mask)
            for v in variants:
                acc[c][v] += ga.harm2map(filters[v][i] * h)
            del h, mp
    maps = {c: acc[c] for c in _PARTS}
    maps["total"] = {v: sum(maps[c][v] for c in _PARTS) for v in variants}
    return Residuals(int(written.seed), g, ilc.mask, maps,
                     {v: np.asarray(ilc.spectra[f"cl_tot_{v}"], float) for v in variants},
                     {v: np.asarray(ilc.weights[v], float) for v in variants}, info, {})
