"""Writing one simulated sky: the FITS maps, mask, hits, τ, truth catalogue and truth files.

Outputs (under ``out_dir``): ``maps/{channel}_split{k}.fits`` (CAR WCS, BUNIT uK_CMB, the
backend in card ``KSZBACK``: ``flat`` or ``car``, also on the mask, hits and τ files),
``mask.fits``, ``hits.fits`` (relative hit counts, when inhomogeneous noise is on),
``truth.json`` (config, seed, streams, geometry, channels, component amplitudes, source
numbers, injected spectra sampled every 20 multipoles and measured component spectra),
``truth_spectra.npz`` (the injected ℓ-indexed spectra at full resolution), ``tau.fits``
(the τ field modulating the patchy kSZ, ``output.write_tau``), ``patchy_ksz.fits``
(unbeamed patchy kSZ, ``output.write_patchy_ksz``), ``catalog.npz`` (positions, fluxes per
channel and SED parameters of the sources above ``output.catalog_min_mjy``, and the
clusters above ``output.catalog_min_y_arcmin2``) and, with ``preview``,
``preview_maps.png`` and ``preview_spectra.png``.

The maps are the ones :meth:`SkySimulator.draw` returns (the same code draws them), cast
to ``output.dtype``. Everything is written into a temporary sibling folder and moved into
place only when all of it succeeded (:class:`~ksztri_infer.flatsky.io.atomic_dir`), so a
failed or interrupted run leaves no partial output. Maps are not multiplied by the mask;
``mask.fits`` holds the apodized analysis mask.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import as_dict
from ..flatsky import atomic_dir, atomic_path, write_map
from ..outputs import write_json

__all__ = ["write_sky"]


@dataclass(frozen=True)
class _WritePlan:
    """What one written sky needs besides the simulator: its seed, the components drawn,
    the binner of the measured spectra (ℓ bins of ``truth.json``), the map header's WCS,
    the maps' dtype, the Fourier-mode mask, whether to draw previews, the start time."""

    seed: int
    active: Any
    binner: Any
    wcs: Any
    dtype: np.dtype
    fmask: Any
    preview: bool
    t0: float


def write_sky(sim, out_dir, seed: int | None = None, preview: bool = False,
              progress: bool = False) -> dict:
    """Draw one sky of ``sim`` (a :class:`~ksztri_infer.sky.draw.SkySimulator`) and write it.

    Returns the truth dict (what ``truth.json`` holds).
    """
    t0 = time.time()
    seed = sim._check_seed(seed)
    out_dir = Path(out_dir)
    g = sim.geometry
    wcs = sim.map_wcs()
    dtype = np.dtype(sim.cfg.output.dtype)
    fmask = sim.fourier_mask()
    edges = np.unique(np.concatenate([np.arange(0, 2000, 100), np.arange(2000, 10001, 250)]))
    edges = edges[(edges >= 2 * max(g.fundamental)) & (edges <= min(sim.lmax, g.nyquist))]
    binner = g.binner(edges)
    active = sim.active_components()
    plan = _WritePlan(seed, active, binner, wcs, dtype, fmask, preview, t0)
    with atomic_dir(out_dir) as tmp:
        bar = _progress(progress, total=len(sim.instrument.channels) * sim.n_splits + 2)
        try:
            truth = _write_all(sim, tmp, plan, bar)
        finally:
            bar.close()
    return truth


def _write_all(sim, out_dir, plan: _WritePlan, bar):
    """Write every file of one sky into ``out_dir`` (module doc); returns the truth dict."""
    g = sim.geometry
    seed, wcs, dtype, binner = plan.seed, plan.wcs, plan.dtype, plan.binner
    maps_dir = out_dir / "maps"
    maps_dir.mkdir()
    fields = sim.draw_fields(seed, plan.active, keep_parts=True)
    measured = {"ell_centers": binner.mode_centers.tolist(), "bb": {}, "channels": {}}
    for name, h in fields.parts.items():
        measured["bb"][name] = _measured(sim, binner, name, h)
    back = {"KSZBACK": sim.backend}
    if fields.tau is not None and sim.cfg.output.write_tau:
        write_map(out_dir / "tau.fits", g.harm2map(fields.tau), g, dtype=dtype, wcs=wcs, unit="",
                  header_cards={"CONTENT": "patchy-kSZ modulation tau", "SEED": seed, **back})
    if sim.cfg.output.write_patchy_ksz and "patchy_ksz" in fields.parts:
        write_map(out_dir / "patchy_ksz.fits", g.harm2map(fields.parts["patchy_ksz"]), g,
                  dtype=dtype, wcs=wcs, header_cards={"CONTENT": "patchy kSZ, unbeamed",
                                                      "SEED": seed, **back})
    fields.parts.clear()  # the blackbody components are no longer needed
    bar.update(1)
    hits = sim.hits(seed)
    if hits is not None:
        write_map(out_dir / "hits.fits", hits, g, unit="relative hits", dtype=np.float32, wcs=wcs,
                  header_cards=back)
    write_map(out_dir / "mask.fits", sim.mask(), g, unit="", dtype=np.float32, wcs=wcs,
              header_cards=back)
    bar.update(1)
    written, coadds = _write_channels(sim, out_dir, plan, fields, hits, measured, bar)
    _write_catalog(sim, out_dir / "catalog.npz", fields)
    truth = _truth(sim, seed, fields.info, measured, written, time.time() - plan.t0)
    spectra = {f"{ch.name}__{k}": v for ch in sim.instrument.channels
               for k, v in sim.expected_spectra(ch).items()}
    spectra["cl_tautau"] = sim.cl_tautau
    spectra["cl_pksz"] = sim.cl_pksz
    with atomic_path(out_dir / "truth_spectra.npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **spectra)
    write_json(out_dir / "truth.json", truth)
    if plan.preview:
        from .preview import write_preview

        write_preview(sim, out_dir, coadds, measured, truth)
    return truth


def _write_channels(sim, out_dir, plan: _WritePlan, fields, hits, measured, bar):
    """Write every channel's split maps (``maps/{channel}_split{k}.fits``), recording the
    channel's measured component spectra in ``measured``; returns the written paths
    (relative to ``out_dir``) and, with previews, the channels' coadds (every 4th pixel)."""
    g = sim.geometry
    maps_dir = out_dir / "maps"
    written, coadds = [], {}
    for ch in sim.instrument.channels:
        parts = {}
        maps = sim.channel_maps(fields, ch, plan.seed, hits, plan.fmask, plan.active, parts)
        measured["channels"][ch.name] = {k: _measured(sim, plan.binner, k, v) for k, v in parts.items()}
        del parts
        coadd = np.zeros(g.shape) if plan.preview else None
        first = None
        for k, m in enumerate(maps):
            path = maps_dir / f"{ch.name}_split{k}.fits"
            if ch.shared_splits and first is not None:
                _copy_atomic(first, path)
            else:
                write_map(path, m, g, dtype=plan.dtype, wcs=plan.wcs,
                          header_cards={"CHANNEL": ch.name, "SPLIT": k, "FREQ": ch.freq_ghz,
                                        "FWHM": ch.fwhm_arcmin, "SEED": plan.seed,
                                        "KSZBACK": sim.backend})
                if coadd is not None:
                    coadd += m if not ch.shared_splits else m * sim.n_splits
                first = path
            written.append(str(path.relative_to(out_dir)))
            bar.update(1)
        if coadd is not None:
            coadds[ch.name] = (coadd / sim.n_splits)[::4, ::4].astype(np.float32)
        del maps
    return written, coadds


def _write_catalog(sim, path, fields) -> None:
    """Truth catalogue (npz, no pickles) of bright sources and of clusters.

    ``{radio,dusty}_{y_arcmin,x_arcmin,s_ref_jy,<sed params>,flux_<channel>_jy}`` for
    sources with S_ref ≥ ``output.catalog_min_mjy``; ``clusters_{y_arcmin,x_arcmin,
    y_arcmin2,theta500_arcmin}`` for Y ≥ ``output.catalog_min_y_arcmin2``; positions
    from the map's first-pixel corner (pixel (i, j) spans [i, i+1) × res).
    """
    out = {}
    smin = sim.cfg.output.catalog_min_mjy * 1e-3
    for name, pop in (("radio", sim.radio), ("dusty", sim.dusty)):
        cat = getattr(fields, name)
        if cat is None:
            continue
        sel = cat.s_ref >= smin
        out[f"{name}_y_arcmin"] = cat.y_arcmin[sel]
        out[f"{name}_x_arcmin"] = cat.x_arcmin[sel]
        out[f"{name}_s_ref_jy"] = cat.s_ref[sel]
        out[f"{name}_nu_ref_ghz"] = np.array(pop.nu_ref)
        for k, v in cat.params.items():
            out[f"{name}_{k}"] = v[sel]
        _positions_deg(out, name, cat, sel)
        for ch in sim.instrument.channels:
            out[f"{name}_flux_{ch.name}_jy"] = pop.flux(cat, ch.freq_ghz)[sel]
    if fields.clusters is not None:
        cat = fields.clusters
        sel = cat.y_int >= sim.cfg.output.catalog_min_y_arcmin2
        out["clusters_y_arcmin"] = cat.y_arcmin[sel]
        out["clusters_x_arcmin"] = cat.x_arcmin[sel]
        out["clusters_y_arcmin2"] = cat.y_int[sel]
        out["clusters_theta500_arcmin"] = cat.theta500[sel]
        _positions_deg(out, "clusters", cat, sel)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **out)


def _truth(sim, seed, info, measured, written, elapsed) -> dict:
    comp = sim.cfg.components
    step = 20
    ell_s = sim.ell[::step]
    chans = []
    injected = {"ell": ell_s.tolist(), "channels": {}}
    d3000 = {}
    for ch in sim.instrument.channels:
        d = asdict(ch)
        d["split_noise_uk_arcmin"] = ch.split_noise_uk_arcmin(sim.n_splits)
        chans.append(d)
        ex = sim.expected_spectra(ch)
        injected["channels"][ch.name] = {k: v[::step].tolist() for k, v in ex.items()}
        d3000[ch.name] = {k: float(v[3000] * 3000 * 3001 / (2 * np.pi))
                          for k, v in ex.items() if v.size > 3000 and k != "noise_split"}
        for name, pop in (("radio", sim.radio), ("dusty", sim.dusty)):
            cut = getattr(comp, name).s_cal_mjy
            if sim.enabled(name) and cut is not None:
                d3000[ch.name][f"{name}_below_s_cal"] = float(
                    pop.cl_uk(ch.freq_ghz, s_cut=cut * 1e-3) * 3000 * 3001 / (2 * np.pi))
    streams = ([["cmb", "unlensed"], ["cmb", "phi"], ["patchy_ksz", "g"],
                ["patchy_ksz", "tau"], ["late_ksz"], ["tsz"], ["cib_clustered"], ["radio"],
                ["dusty"], ["hits"]]
               + [["noise", c.name, k] for c in sim.instrument.channels
                  for k in range(1 if c.shared_splits else sim.n_splits)])
    return {
        "seed": seed,
        "streams": {"generator": "numpy PCG64 from SeedSequence(seed, spawn_key=keys(names))",
                    "names": streams},
        "geometry": sim.geometry_truth(),
        "instrument": {"preset": sim.instrument.name, "n_splits": sim.n_splits,
                       "fourier_mask": sim.instrument.fourier_mask,
                       "fourier_mask_applied": bool(sim.cfg.output.apply_fourier_mask),
                       "channels": chans},
        "components": {
            name: {**as_dict(getattr(comp, name)),
                   **({"n_drawn": info.get(f"n_{name}")} if f"n_{name}" in info else {})}
            for name in ("cmb", "patchy_ksz", "late_ksz", "tsz", "radio", "dusty",
                         "cib_clustered")
        } | {"point_sources": as_dict(comp.point_sources)},
        "n_clusters": info.get("n_clusters"),
        "patchy_ksz_clipped_fraction": info.get("patchy_ksz_clipped_fraction"),
        "d3000_injected": d3000,
        "units": {"maps": "uK_CMB", "spectra": "uK_CMB^2 (raw C_ell, unbeamed)",
                  "cl_tautau": "dimensionless"},
        "injected_spectra": injected,
        "measured_spectra": measured,
        "maps": written,
        "config": as_dict(sim.cfg),
        "elapsed_s": elapsed,
    }


def _measured(sim, binner, name: str, h) -> list:
    """Binned spectrum of component ``name``'s harmonic field for ``truth.json`` (× the
    simulator's :meth:`measured_scale`: 1/f_sky for components built in pixels on the sphere)."""
    cl = binner.spectrum(h)
    scale = sim.measured_scale(name)
    return (cl if scale == 1.0 else cl * scale).tolist()


def _positions_deg(out: dict, name: str, cat, sel) -> None:
    """The drawn positions ``{name}_dec_deg`` / ``{name}_ra_deg`` of a catalogue on the sphere."""
    for key in ("dec_deg", "ra_deg"):
        if getattr(cat, key, None) is not None:
            out[f"{name}_{key}"] = getattr(cat, key)[sel]


class _progress:
    def __init__(self, enabled, total):
        self.bar = None
        if enabled:
            from tqdm import tqdm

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
