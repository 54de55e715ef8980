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

Holes (inpainting) are refused: a constrained realisation is not a linear function of
the maps, so the difference of two skies would not isolate the foregrounds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..flatsky import spectrum_to_grid
from ..preprocess import ArraySplitMaps, compute_ilc, find_sources
from ..preprocess.sources import beam_grid, point_source_model_harm
from ..seds import uk_per_jy_sr

__all__ = ["FOREGROUNDS", "COMPONENT_NAMES", "Residuals", "ResidualBuilder"]

#: foreground components of the simulator, in report order
FOREGROUNDS = ("tsz", "radio", "dusty", "cib_clustered", "late_ksz")
#: what a :class:`Residuals` holds: the components, the unattributed models, the total
COMPONENT_NAMES = (*FOREGROUNDS, "unattributed", "total")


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


class ResidualBuilder:
    """Residual maps (module doc) for a simulator, a sources config and an ILC config.

    ``subtract=False`` skips source and cluster finding (then r_v = ILC_w[B * fg]).
    """

    def __init__(self, simulator, sources_cfg: dict | None, ilc_cfg: dict | None, variants,
                 subtract: bool = True, detect_in_mask: bool = False):
        self.sim = simulator
        self.sources_cfg = dict(sources_cfg or {})
        if self.sources_cfg.get("holes", {}).get("enabled", False):
            raise ValueError("config key sources.holes.enabled: inpainting is not linear, the "
                             "foreground residual needs subtraction only")
        self.variants = list(dict.fromkeys(variants))
        self.ilc_cfg = {**dict(ilc_cfg or {}), "variants": self.variants}
        self.subtract = bool(subtract)
        self.mask = simulator.mask()
        #: where detections are allowed (pixels with window ≥ ``filter.mask_min``): the
        #: mask when ``detect_in_mask``, else everywhere on the periodic patch
        self.mask_detect = self.mask if detect_in_mask else None

    def foregrounds_on(self) -> list:
        return [c for c in FOREGROUNDS if self.sim.enabled(c)]

    def __call__(self, seed: int) -> Residuals:
        sim, mask = self.sim, self.mask
        r = sim.draw(seed, keep_components=True)
        g = r.geometry
        chans = r.channels
        freqs = {c.name: c.freq_ghz for c in chans}
        fwhm = {c.name: c.fwhm_arcmin for c in chans}
        splits = ArraySplitMaps.from_realization(r, mask)
        info = {"seed": int(seed), **{k: int(v) if isinstance(v, (int, np.integer)) else v
                                      for k, v in r.fields.info.items()}}
        names = [c.name for c in chans]
        models_pt = {c: np.zeros(g.hshape, complex) for c in names}
        models_cl = {c: np.zeros(g.hshape, complex) for c in names}
        dets = {}
        if self.subtract:
            res = find_sources(splits, self.sources_cfg, window=self.mask_detect)
            cleaned = {c: res.cleaned(splits, c) for c in res.channels}
            for c in names:
                if c in res.point_sources:
                    det = res.point_sources[c]
                    dets[c] = det
                    models_pt[c] = point_source_model_harm(g, det, beam_grid(g, fwhm[c]),
                                                           float(uk_per_jy_sr(freqs[c])))
                models_cl[c] = res.models[c] - models_pt[c]
            info["n_point_sources"] = dict(res.summary["n_point_sources"])
            info["n_clusters_found"] = int(res.summary["n_clusters"])
            info["sigma_mjy"] = {c: float(v) for c, v in res.sigma_mjy.items()}
            info["snr_min"] = float(res.cfg["sources"]["snr_min"])
        else:
            cleaned = {c: [splits.read(c, k) for k in range(splits.n_splits)] for c in names}
        ilc = compute_ilc(ArraySplitMaps(g, cleaned, freqs, fwhm, mask), self.ilc_cfg,
                          keep_maps=False)
        del cleaned
        cl_tot = {v: np.asarray(ilc.spectra[f"cl_tot_{v}"], float) for v in self.variants}

        # per-channel residuals of every component (real maps, beamed)
        per = {c: {} for c in (*FOREGROUNDS, "unattributed")}
        for ch in chans:
            n = ch.name
            b2d = spectrum_to_grid(sim.beam(ch), g.lmap)
            comps = r.channel_components[n]
            beamed = {c: g.harm2map(comps[c] * b2d) if c in comps else None for c in FOREGROUNDS}
            m_radio = np.zeros(g.hshape, complex)
            m_dusty = np.zeros(g.hshape, complex)
            m_none = np.zeros(g.hshape, complex)
            det = dets.get(n)
            if det is not None and len(det):
                fr, fd = _attribution(det, beamed["radio"], beamed["dusty"])
                bg, u = beam_grid(g, fwhm[n]), float(uk_per_jy_sr(freqs[n]))
                for frac, acc in ((fr, m_radio), (fd, m_dusty), (1.0 - fr - fd, m_none)):
                    if np.any(frac != 0):
                        acc += point_source_model_harm(
                            g, type(det)(det.iy, det.ix, det.amp * frac, det.err, det.snr, det.extra),
                            bg, u)
            models = {"tsz": models_cl[n], "radio": m_radio, "dusty": m_dusty}
            for c in FOREGROUNDS:
                mp = beamed[c] if beamed[c] is not None else np.zeros(g.shape)
                if c in models and np.any(models[c] != 0):
                    mp = mp - g.harm2map(models[c])
                per[c][n] = mp
            per["unattributed"][n] = -g.harm2map(m_none)
        maps = {}
        for c, chmaps in per.items():
            one = ArraySplitMaps(g, {n: [chmaps[n]] for n in names}, freqs, fwhm, mask)
            maps[c] = ilc.split_maps(one, 0)
        maps["total"] = {v: sum(maps[c][v] for c in per) for v in self.variants}
        return Residuals(int(seed), g, mask, maps, cl_tot,
                         {v: np.asarray(ilc.weights[v], float) for v in self.variants}, info,
                         r.catalog)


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
