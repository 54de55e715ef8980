"""``ksztri sources`` on CAR maps: :func:`.source_pipeline.find_sources` on the sphere.

``docs/sphere.md``, "Sources on the sphere". The same steps, config and outputs as on the
flat grid (:mod:`.source_pipeline`); what differs is the geometry's tools
(:mod:`.sphere_sources`, :mod:`.sphere_inpaint`) and that the models are maps: each
channel's model (every detected source and cluster, beam-convolved, μK_CMB) is painted on
the CAR pixels and subtracted from every split in pixel space. Memory: detection keeps
each channel's split coadd as a map (not its alms: at 1′ an alm array to ℓ = 10799 is
0.9 GB) and transforms it when it is searched.
"""

from __future__ import annotations

import numpy as np

from ..seds import uk_per_jy_sr
from ..seeding import stream
from .holes import hole_channels
from .map_files import require_power
from .source_pipeline import SourceResult, _plan, load_sources_config
from .sources import source_table
from .sphere_inpaint import inpaint_splits_car
from .sphere_sources import (
    car_search,
    cluster_model_maps,
    find_clusters_car,
    find_point_sources_car,
    hole_centres_car,
    point_source_model_map,
)

__all__ = ["CarSourceResult", "find_sources_car", "analysis_window", "EDGE_TAPER_ARCMIN"]


class CarSourceResult(SourceResult):
    """:class:`~.source_pipeline.SourceResult` of CAR maps: ``models[channel]`` is the model
    map (μK_CMB on the CAR pixels) and ``search`` the :class:`~.sphere_sources.CarSearch`."""

    search = None

    def cleaned_and_inpainter(self, split_set, channel: str) -> tuple:
        """The splits of ``channel`` minus its model map, the holes (spherical caps)
        inpainted in the hole channels, and the split mean's inpainter (None without holes);
        the draws from ``stream(holes.seed, "inpaint", channel)`` as on the flat grid."""
        h = self.cfg.holes
        mod = self.models[channel]
        out = [split_set.read(channel, k) - mod for k in range(self.n_splits)]
        inp = None
        if h.enabled and channel in hole_channels(h, self.specs):
            hy, hx = self.holes
            out, inp = inpaint_splits_car(self.search, out, hy, hx, h.radius_arcmin, h.context_arcmin,
                                          stream(h.seed, "inpaint", channel))
        return out, inp


#: the cosine taper from the footprint's border (arcmin) of CAR maps that come with no
#: window (no ``mask.fits``, no ``filter.mask_file``): a hard-edged footprint's step would
#: ring through the filters and its leakage dominate the high-ℓ power
EDGE_TAPER_ARCMIN = 30.0


def analysis_window(split_set, window=None) -> np.ndarray:
    """The window W of a CAR search: ``filter.mask_file``'s (``window``), else the folder's
    ``mask.fits`` (the apodized analysis mask the simulator writes and ``ksztri ilc``
    applies), else — a map of ones — a cosine taper over :data:`EDGE_TAPER_ARCMIN` from the
    footprint's border (none in RA on a map spanning 360°)."""
    if window is not None:
        return np.clip(np.asarray(window, float), 0.0, 1.0)
    w = np.asarray(split_set.mask(), float)
    if not np.all(w == 1.0):
        return w
    from .sphere_filter import pixel_radec

    g = split_set.geometry
    ny, nx = g.shape
    cdelt = np.abs(np.asarray(g.wcs.wcs.cdelt, float)) * 60.0
    iy, ix = np.arange(ny), np.arange(nx)
    dy = np.minimum(iy + 0.5, ny - iy - 0.5) * cdelt[1]
    if g.fullsky or nx * cdelt[0] >= 360.0 * 60.0 - 1e-6:
        d = np.broadcast_to(dy[:, None], (ny, nx))
    else:
        cos = np.cos(pixel_radec(g, iy, 0)[0])
        dx = np.minimum(ix + 0.5, nx - ix - 0.5) * cdelt[0]
        d = np.minimum(dy[:, None], cos[:, None] * dx[None, :])
    if g.fullsky:
        return np.ones((ny, nx))
    return 0.5 * (1 - np.cos(np.pi * np.clip(d / EDGE_TAPER_ARCMIN, 0.0, 1.0)))


def _coadd(split_set, channel: str) -> np.ndarray:
    acc = np.array(split_set.read(channel, 0), float)
    for k in range(1, split_set.n_splits):
        acc += split_set.read(channel, k)
    return acc / split_set.n_splits


def find_sources_car(split_set, cfg=None, window: np.ndarray | None = None) -> CarSourceResult:
    """:func:`.source_pipeline.find_sources` for CAR split maps (``split_set.geometry`` a
    :class:`~ksztri_infer.sphere.CarGeometry`, alms to the filter's band-limit)."""
    cfg = load_sources_config(cfg)
    geom, n_splits = split_set.geometry, split_set.n_splits
    plan = _plan(cfg, split_set)
    search = car_search(geom, plan.settings, analysis_window(split_set, window), cfg.filter.mask_min)
    specs = plan.specs
    coadds = {c: _coadd(split_set, c) for c in plan.names}
    models = {c: np.zeros(geom.shape) for c in plan.names}
    dets, tables, snr_maps, sigmas = {}, [], {}, {}
    where = (f"in the filter range {plan.settings.lmin:g} ≤ ℓ ≤ "
             f"{'Nyquist' if plan.settings.lmax is None else f'{plan.settings.lmax:g}'}")
    kept_alm = search.kept[geom.lmap_int]
    for c in plan.names:
        harm = search.harm(coadds[c])
        require_power(split_set, c, harm, kept_alm, where)
        if cfg.sources.enabled and c in plan.src_names:
            u = float(uk_per_jy_sr(specs[c]["freq_ghz"]))
            det, snr, mf = find_point_sources_car(search, coadds[c], harm, specs[c]["fwhm_arcmin"], u,
                                                  cfg.sources.snr_min, cfg.sources.deblend_arcmin)
            point_source_model_map(search, det, specs[c]["fwhm_arcmin"], u, out=models[c])
            tables.append(source_table(geom, det, c, specs[c]["freq_ghz"]))
            dets[c], snr_maps[c], sigmas[c] = det, snr, mf.sigma * 1e3
        del harm
    clusters = None
    if cfg.clusters.enabled and plan.cl_names:
        cc = cfg.clusters
        clusters, snr_maps["clusters"] = find_clusters_car(
            search, [coadds[c] - models[c] for c in plan.cl_names],
            [specs[c]["freq_ghz"] for c in plan.cl_names], [specs[c]["fwhm_arcmin"] for c in plan.cl_names],
            cc.theta500_arcmin, cc.snr_min, cc.deblend_arcmin)
        cmods = cluster_model_maps(search, clusters, [specs[c]["freq_ghz"] for c in plan.names],
                                   [specs[c]["fwhm_arcmin"] for c in plan.names])
        for c, m in zip(plan.names, cmods):
            models[c] += m
    del coadds
    hole_dets = {c: dets[c] for c in plan.hole_names if c in dets}
    hy, hx, weight = hole_centres_car(cfg.holes, search, hole_dets, clusters)
    summary = {
        "channels": {c: specs[c] for c in plan.names},
        "n_splits": n_splits,
        "n_point_sources": {c: len(d) for c, d in dets.items()},
        "point_source_sigma_mjy": sigmas,
        "n_clusters": 0 if clusters is None else len(clusters),
        "cluster_channels": plan.cl_names if cfg.clusters.enabled else [],
        "n_holes": int(hy.size),
        "backend": "car",
        "lmax": int(geom.lmax),
        "config": _config_dict(cfg),
        "elapsed_s": None,
    }
    out = CarSourceResult(geom, n_splits, cfg, plan.names, specs, models, dets, clusters, tables,
                          snr_maps, sigmas, (hy, hx), weight, summary, search.valid)
    out.search = search
    return out


def _config_dict(cfg):
    from ..config import as_dict

    return as_dict(cfg)
