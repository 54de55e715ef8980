"""Writing the outputs of ``ksztri sources``: cleaned maps, catalogues, holes, summary, plot.

The thin writer around :func:`~ksztri_infer.preprocess.source_pipeline.find_sources`:
everything goes into an :class:`~ksztri_infer.flatsky.io.atomic_dir`, so a failed run
leaves no partial output folder. :func:`read_sources` reads the catalogues back (the
detections whose models were subtracted, e.g. for the foreground template of that sky).
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..flatsky import ARCMIN, atomic_dir, write_map
from ..maps_backend import output_cards
from ..outputs import pyplot, save_figure, write_json
from ..readers import InputError
from .clusters import cluster_table
from .map_files import read_json, read_table
from .search_mask import restricted_mask
from .sources import Detections, source_table

__all__ = ["write_sources", "read_sources", "WrittenSources"]


def write_sources(result, split_set, out_dir: Path, plots: bool, t0: float) -> None:
    """Write a :class:`~.source_pipeline.SourceResult` (cleaning one channel at a time).

    The models of the channels written are released from ``result.models``; the summary
    gets its ``elapsed_s`` (seconds since ``t0``).
    """
    geom, cfg = result.geometry, result.cfg
    h = cfg.holes
    cards, wcs = output_cards(geom)  # CAR: KSZBACK = 'car' and its WCS; flat: as before
    with atomic_dir(out_dir) as tmp:
        (tmp / "maps").mkdir()
        # subtraction (and inpainting), one channel's splits at a time
        for c in result.channels:
            out = result.cleaned(split_set, c)
            del result.models[c]
            spec = result.specs[c]
            for k, m in enumerate(out):
                write_map(tmp / "maps" / f"{c}_split{k}.fits", m, geom,
                          header_cards={**cards, "CHANNEL": c, "SPLIT": k, "FREQ": spec["freq_ghz"],
                                        "FWHM": spec["fwhm_arcmin"], "SRCSUB": True,
                                        "INPAINT": bool(h.enabled)}, wcs=wcs)
            del out
        cl_det = result.clusters
        _write_table(tmp / "point_sources.fits", result.tables, geom, "point")
        _write_table(tmp / "clusters.fits", [] if cl_det is None else [cluster_table(geom, cl_det)],
                     geom, "cluster")
        if result.hole_weight is not None:
            write_map(tmp / "holes.fits", result.hole_weight, geom, header_cards=cards, unit="", wcs=wcs)
        _write_mask(result, split_set, tmp, cards, wcs)
        if plots:
            _plot(tmp / "sources_snr.png", geom, result.snr_maps, result.point_sources, cl_det, cfg)
        result.summary["elapsed_s"] = round(time.time() - t0, 3)
        write_json(tmp / "sources_summary.json", result.summary)


def _write_mask(result, split_set, tmp: Path, cards: dict, wcs) -> None:
    """The analysis mask travels with the maps (``ksztri ilc`` masks the splits with it):
    the folder's ``mask.fits`` copied, or — where some pixels were not searched — that
    mask zeroed there with a taper (:mod:`.search_mask`; summary key ``mask_restricted``)."""
    mask = Path(split_set.root) / "mask.fits" if getattr(split_set, "root", None) else None
    has_mask = mask is not None and mask.is_file()
    out = restricted_mask(result.geometry, split_set.mask() if has_mask else None, result.searched,
                          result.cfg.filter.mask_apod_arcmin)
    if out is not None:
        write_map(tmp / "mask.fits", out, result.geometry, header_cards=cards, unit="", wcs=wcs)
        result.summary["mask_restricted"] = {
            "apod_arcmin": result.cfg.filter.mask_apod_arcmin,
            "searched_fraction": round(float(np.mean(result.searched)), 6)}
    elif has_mask:
        shutil.copyfile(mask, tmp / "mask.fits")


@dataclass
class WrittenSources:
    """The catalogues of a ``ksztri sources`` folder: ``specs`` (per channel processed,
    ``{freq_ghz, fwhm_arcmin}``, as the models used), ``point_sources`` (per channel,
    :class:`~.sources.Detections` with ``amp`` in Jy), ``clusters`` (Detections with ``amp``
    = Y in sr and ``extra["theta500"]`` in arcmin; ``None`` when cluster finding was off),
    ``summary`` (``sources_summary.json``), ``cfg`` (its config, validated:
    :func:`~.source_pipeline.load_sources_config`)."""

    specs: dict
    point_sources: dict
    clusters: object
    summary: dict
    cfg: object = None

    def point_source_models_harm(self, geometry) -> dict:
        """Per channel the subtracted point-source models, harmonic (μK_CMB·sr,
        beam-convolved), as :func:`~.source_pipeline.find_sources` builds them."""
        from ..seds import uk_per_jy_sr
        from .sources import beam_grid, point_source_model_harm

        out = {c: np.zeros(geometry.hshape, complex) for c in self.specs}
        for c, det in self.point_sources.items():
            spec = self.specs[c]
            out[c] = point_source_model_harm(geometry, det, beam_grid(geometry, spec["fwhm_arcmin"]),
                                             float(uk_per_jy_sr(spec["freq_ghz"])))
        return out

    def cluster_models_harm(self, geometry) -> dict:
        """Per channel the subtracted cluster models, harmonic (as find_sources builds them)."""
        from .clusters import cluster_model_harm

        names = list(self.specs)
        if self.clusters is None or not len(self.clusters):
            return {c: np.zeros(geometry.hshape, complex) for c in names}
        mods = cluster_model_harm(geometry, self.clusters, [self.specs[c]["freq_ghz"] for c in names],
                                  [self.specs[c]["fwhm_arcmin"] for c in names])
        return dict(zip(names, mods))

    def models_harm(self, geometry) -> dict:
        """Per channel everything ``ksztri sources`` subtracted from every split (harmonic)."""
        pt, cl = self.point_source_models_harm(geometry), self.cluster_models_harm(geometry)
        return {c: pt[c] + cl[c] for c in self.specs}


def read_sources(out_dir) -> WrittenSources:
    """Read the catalogues and summary ``ksztri sources`` wrote to ``out_dir`` (the inverse
    of :func:`write_sources` for what the models need; positions and fluxes are float64
    in the tables, so the models rebuilt are those subtracted). Every file is checked: a
    damaged or inconsistent one is one InputError naming it (:mod:`.map_files`)."""
    out_dir = Path(out_dir)
    path = out_dir / "sources_summary.json"
    if not path.is_file():
        raise ValueError(f"{out_dir} is not a ksztri sources output (no sources_summary.json)")
    summary = read_json(path, "sources summary", keys=_SUMMARY_KEYS)
    specs, cfg = _summary_parts(summary, path)
    pts = {}
    t = read_table(out_dir / "point_sources.fits", "point-source catalogue", _POINT_COLUMNS)
    chan = np.array([x.decode() if isinstance(x, bytes) else str(x) for x in t["channel"]])
    for c in summary["n_point_sources"]:
        sel = chan == c
        pts[c] = Detections(*(np.asarray(t[k][sel], float) for k in ("y_pix", "x_pix")),
                            np.asarray(t["flux"][sel], float) * 1e-3,
                            np.asarray(t["flux_err"][sel], float) * 1e-3, np.asarray(t["snr"][sel], float),
                            {})
        if int(sel.sum()) != int(summary["n_point_sources"][c]):
            raise ValueError(f"{out_dir}: point_sources.fits holds {int(sel.sum())} sources of {c}, "
                             f"the summary {summary['n_point_sources'][c]}")
    clusters = None
    if cfg.clusters.enabled and summary.get("cluster_channels"):
        t = read_table(out_dir / "clusters.fits", "cluster catalogue", _CLUSTER_COLUMNS)
        a2 = ARCMIN**2
        clusters = Detections(np.asarray(t["y_pix"], float), np.asarray(t["x_pix"], float),
                              np.asarray(t["Y"], float) * a2, np.asarray(t["Y_err"], float) * a2,
                              np.asarray(t["snr"], float), {"theta500": np.asarray(t["theta500"], float)})
        if len(clusters) != int(summary["n_clusters"]):
            raise ValueError(f"{out_dir}: clusters.fits holds {len(clusters)} clusters, the summary "
                             f"{summary['n_clusters']}")
    return WrittenSources(specs, pts, clusters, summary, cfg)


_SUMMARY_KEYS = ("channels", "n_point_sources", "point_source_sigma_mjy", "n_clusters", "config")
_POINT_COLUMNS = ("channel", "y_pix", "x_pix", "flux", "flux_err", "snr")
_CLUSTER_COLUMNS = ("y_pix", "x_pix", "Y", "Y_err", "snr", "theta500")


def _summary_parts(summary: dict, path: Path):
    """The channel specs and the validated config of a sources summary (InputError naming
    ``path`` when a value is not what :func:`write_sources` writes)."""
    from ..config import ConfigError
    from .source_pipeline import load_sources_config

    try:
        cfg = load_sources_config(summary["config"])
    except ConfigError as exc:
        raise InputError(f"sources summary {path}: its config: {exc}") from exc
    try:
        specs = {c: {"freq_ghz": float(v["freq_ghz"]), "fwhm_arcmin": float(v["fwhm_arcmin"])}
                 for c, v in summary["channels"].items()}
        counts = {c: int(n) for c, n in summary["n_point_sources"].items()}
        sigma = {c: float(v) for c, v in summary["point_source_sigma_mjy"].items()}
        n_clusters = int(summary["n_clusters"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"sources summary {path} is not what ksztri sources writes "
                         f"({type(exc).__name__}: {exc})") from exc
    bad = [c for c in counts if c not in specs or counts[c] < 0] + [c for c in sigma if c not in specs]
    if bad or n_clusters < 0 or not all(np.isfinite(list(sigma.values()))):
        raise InputError(f"sources summary {path}: inconsistent channels or counts ({bad or 'counts'})")
    return specs, cfg


def _write_table(path, tables, geom, kind):
    from astropy.table import Table, vstack

    if tables:
        t = vstack(tables, metadata_conflicts="silent") if len(tables) > 1 else tables[0]
    else:
        empty = Detections(*(np.zeros(0) for _ in range(5)), {"theta500": np.zeros(0)})
        if kind == "point":
            t = source_table(geom, empty, "", 1.0)
        else:
            t = cluster_table(geom, empty)
    t = Table(t)
    t.meta.update(output_cards(geom)[0])  # CAR: KSZBACK = 'car' in the table's header
    t.write(path, format="fits", overwrite=True)


def _plot(path, geom, snr_maps, src_dets, cl_det, cfg):
    plt = pyplot()
    n = len(snr_maps)
    ncol = min(3, n)
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 4.6 * nrow), squeeze=False)
    if getattr(geom, "kernel_form", "cartesian") == "casimir":  # CAR: pixel-axis arcmin, as the tables
        ry, rx = (abs(float(c)) * 60.0 for c in geom.wcs.wcs.cdelt[::-1])
    else:
        ry, rx = (r / ARCMIN for r in geom.res_yx)
    ext = [0, geom.shape[1] * rx, 0, geom.shape[0] * ry]
    for ax, (name, snr) in zip(axes.flat, snr_maps.items()):
        im = ax.imshow(snr, origin="lower", extent=ext, cmap="RdBu_r", vmin=-6, vmax=6)
        det = cl_det if name == "clusters" else src_dets.get(name)
        if det is not None and len(det):
            ax.scatter((np.mod(det.ix, geom.shape[1]) + 0.5) * rx, (np.mod(det.iy, geom.shape[0]) + 0.5) * ry,
                       s=30, facecolors="none", edgecolors="k", linewidths=0.8)
        thr = (cfg.clusters if name == "clusters" else cfg.sources).snr_min
        ax.set_title(f"{name}: S/N, {0 if det is None else len(det)} detections > {thr:g}")
        ax.set_xlabel("x [arcmin]")
        ax.set_ylabel("y [arcmin]")
        fig.colorbar(im, ax=ax, shrink=0.8)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
