"""Foreground-bias templates ΔC_L^KK from simulations, per component and estimator.

``docs/foregrounds.md``. For ``n_sims`` skies of the built-in simulator (seeds
``seed … seed + n_sims − 1``): residual maps per component after the full sky's own
source subtraction and ILC weights (:mod:`.fg_residual`), moved to the analysis grid of
the measurement (:func:`~.inputs.analysis_grid`); for every estimator of the config
(legs, hardening) the ΔC_L^KK of each component and of the total, mean field and N0
removed (:mod:`.fg_spectra`); the cross terms total − Σ components; ΔA_kSZ of each
against the fiducial kSZ template; and the analytic Poisson template of the
sub-threshold radio and dusty sources through the same estimators (:mod:`.poisson`).

The residual is noise-free and the same in every split, so the cross-split C^× of a
measurement equals the coadd spectrum computed here.

With ``data: {sky, sources, ilc}`` the one realisation is a written, processed sky (the
demo's): its foregrounds redrawn from its ``truth.json``, the models its ``ksztri
sources`` run subtracted and its ``ksztri ilc`` weights (:class:`~.fg_residual.WrittenSky`);
the template is then that sky's own foreground bias, with no scatter over skies (errors
NaN).
"""

from __future__ import annotations

import hashlib
import time

import numpy as np

from .. import __version__
from ..estimator import HARDENING, EstimatorSpec, build_estimator_pair
from ..flatsky.masks import fourier_mask as make_fourier_mask
from ..flatsky.masks import wn
from ..measure.inputs import analysis_grid
from ..measure.kspectra import KPair
from ..theory.filters import filter_pksz
from .config import validate_foreground_config
from .poisson import PoissonPopulation, leg_responses, poisson_dclkk
from .residuals import COMPONENT_NAMES, FOREGROUNDS, ResidualBuilder, WrittenSky
from .spectra import ComponentK, amplitude_weights, dclkk_samples, delta_amplitude

__all__ = ["build_foreground_templates", "cl_tot_hash", "filter_record"]


def cl_tot_hash(cl_tot: dict, lmin: int, lmax: int) -> str:
    """sha256 (short) of every variant's C^tot on [lmin, lmax] (the filter's power)."""
    h = hashlib.sha256()
    for v in sorted(cl_tot):
        h.update(v.encode())
        h.update(np.ascontiguousarray(np.asarray(cl_tot[v], float)[lmin : lmax + 1]).tobytes())
    return h.hexdigest()[:16]


def filter_record(pair, cfg: dict, cl_tot: dict) -> dict:
    """What identifies the filter of one estimator pair (checked when a template loads)."""
    fps = (pair.est["ab"].fingerprint(), pair.est["cd"].fingerprint())
    used = {v: cl_tot[v] for v in pair.variants}
    return {
        "fingerprint": fps[0] if fps[0] == fps[1] else f"{fps[0]}+{fps[1]}",
        "legs": list(pair.legs),
        "lmin": int(cfg["lmin"]),
        "lmax": int(cfg["lmax"]),
        "L_edges": [float(x) for x in cfg["L_edges"]],
        "fourier_mask": dict(cfg["fourier_mask"]),
        "filter_pksz": cfg["filter"]["pksz"],
        "cl_tot_hash": cl_tot_hash(used, int(cfg["lmin"]), int(cfg["lmax"])),
        "convention": "unit",
    }


def _fiducial_binned(L_edges) -> np.ndarray:
    from ..theory import fiducial_template

    return fiducial_template().rebin(L_edges).values


def _read_cl_tot(path, variants) -> dict:
    with np.load(path, allow_pickle=False) as z:
        missing = [v for v in variants if f"cl_tot_{v}" not in z.files]
        if missing:
            raise ValueError(f"filter.cl_tot_file {path} has no cl_tot_{missing[0]}")
        return {v: np.asarray(z[f"cl_tot_{v}"], float) for v in variants}


def build_foreground_templates(config: dict | None = None, progress=None) -> dict:
    """Run the whole template construction (module doc); returns the template dict that
    :func:`~.fg_io.save_foreground_templates` writes."""
    from ..sky import SkySimulator

    t0 = time.time()
    cfg = validate_foreground_config(config)
    variants = list(dict.fromkeys(v for e in cfg["estimators"] for v in e["legs"]))
    data = cfg["data"]
    if data["sky"] is not None:
        # the written sky itself: one realisation, its own models and ILC weights
        written = WrittenSky(data["sky"], data["sources"], data["ilc"], variants)
        sim, mask_native, base_seed = written.sim, written.mask, written.seed
        seeds = [written.seed]

        def realise(seed):
            return written.residuals()
    else:
        sim = SkySimulator(cfg["sky"])
        builder = ResidualBuilder(sim, cfg["sources"], cfg["ilc"], variants, subtract=cfg["subtract"],
                                  detect_in_mask=cfg["detect_in_mask"])
        mask_native, base_seed = builder.mask, cfg["seed"]
        seeds = [cfg["seed"] + i for i in range(cfg["n_sims"])]
        realise = builder
    Lmax = float(cfg["L_edges"][-1])
    native = sim.written_geometry()
    geom = analysis_grid(native, cfg["lmax"], Lmax, cfg["band"])
    mask_an = _crop(native, mask_native, geom)
    w2, w4 = wn(mask_an, 2), wn(mask_an, 4)
    fm = cfg["fourier_mask"]
    fmask = make_fourier_mask(geom, fm["lx"], fm["ly"]) if fm["enabled"] else None

    # pass 1: residuals on the analysis grid (harmonic), the full sky's C^tot and weights
    comps = [c for c in COMPONENT_NAMES if c in (*[f for f in FOREGROUNDS if sim.enabled(f)],
                                                   "unattributed", "total")]
    harms, cl_sky, weights, infos, cats = [], [], [], [], []
    n = len(seeds)
    for i, seed in enumerate(seeds):
        res = realise(seed)
        harms.append({c: {v: native.transfer_harm(native.map2harm(res.maps[c][v]), geom)
                          for v in variants} for c in comps})
        cl_sky.append(res.cl_tot)
        weights.append(res.weights)
        infos.append(res.info)
        if not cfg["subtract"] and data["sky"] is None:
            cats.append(res.catalogs)
        if progress:
            progress(i + 1, n)
    if cfg["filter"]["cl_tot_file"]:
        cl_tot = _read_cl_tot(cfg["filter"]["cl_tot_file"], variants)
    else:
        size = min(cl[v].size for cl in cl_sky for v in variants)
        cl_tot = {v: np.mean([cl[v][:size] for cl in cl_sky], axis=0) for v in variants}
    lmax_grid = int(np.ceil(geom.lmap.max())) + 1
    cl_pksz = filter_pksz(cfg["filter"]["pksz"], lmax_grid)
    cl_grad = None
    if any("lensing" in HARDENING[e["hardening"]] for e in cfg["estimators"]):
        from ..sky.cmb import cmb_spectra

        cl_grad = np.array(cmb_spectra().tt_grad)
    fid = _fiducial_binned(cfg["L_edges"])

    # Poisson populations and the mean ILC responses a^X_ν(ℓ) of the full skies
    pops = []
    if cfg["poisson"]["enabled"]:
        pops = [PoissonPopulation.from_simulator(sim, p) for p in ("radio", "dusty") if sim.enabled(p)]
    freqs = [c.freq_ghz for c in sim.instrument.channels]
    wmean = {v: np.mean([w[v] for w in weights], axis=0) for v in variants}
    s_cut_mjy = poisson_cut_mjy(cfg, infos, sim, pops)
    s_cut = {k: None if v is None else v * 1e-3 for k, v in s_cut_mjy.items()}

    out_est = {}
    for e in cfg["estimators"]:
        spec = EstimatorSpec(cfg["lmin"], cfg["lmax"], cfg["L_edges"][-1], e["hardening"], crop=False)
        est_ab, est_cd = build_estimator_pair(geom, spec, e["legs"], cl_tot, cl_pksz, fmask, cl_grad)
        pair = KPair(est_ab, est_cd, e["legs"], cfg["L_edges"])
        wts = amplitude_weights(pair)
        rec = {"filter": filter_record(pair, cfg, cl_tot), "hardening": e["hardening"],
               "legs": list(e["legs"]), "components": {}}
        for c in comps:
            gauss = cfg["mean_field"] == "gaussian"
            ck = ComponentK(pair, w2, w4, cfg["smooth_2d_pixels"], mask=mask_an,
                            n_mf=cfg["n_mf"] if gauss else 0, seed=base_seed, name=c)
            for seed, h in zip(seeds, harms):
                ck.add(h[c], index=seed)
            d = dclkk_samples(ck, cfg["n0_form"])
            s = d["samples"]
            mean = s.mean(axis=0)
            rec["components"][c] = {
                "dclkk": mean, "dclkk_err": _sem(s), "samples": s,
                "n0": d["n0_mean"], "raw": d["raw"].mean(axis=0),
                "delta_A": delta_amplitude(mean, fid, wts),
                "delta_A_samples": np.array([delta_amplitude(x, fid, wts) for x in s]),
            }
        parts = [c for c in comps if c not in ("total",)]
        tot = rec["components"]["total"]["samples"]
        cross = tot - sum(rec["components"][c]["samples"] for c in parts)
        rec["cross_terms"] = {"dclkk": cross.mean(axis=0), "dclkk_err": _sem(cross)}
        if pops:
            a_legs = leg_responses(wmean, freqs)
            rec["poisson"] = poisson_dclkk(pair, a_legs, freqs, pops, s_cut)
            if cats:  # no subtraction: the realised trispectrum of every drawn catalogue
                rec["poisson_realised"] = {
                    p.name: np.array([poisson_dclkk(pair, a_legs, freqs, [PoissonPopulation.from_catalog(
                        sim, p.name, ct[p.name], mask_native, native.area)])[p.name] for ct in cats])
                    for p in pops}
        rec["amplitude_weights"] = wts
        out_est[e["name"]] = rec
    return {
        "config": cfg, "version": __version__, "L_edges": np.asarray(cfg["L_edges"], float),
        "L_centers": KPair(est_ab, est_ab, ["x"] * 4, cfg["L_edges"]).binner.centers,
        "clkk_fiducial": fid, "components": comps, "estimators": out_est,
        "cl_tot": cl_tot, "w2": w2, "w4": w4, "n_sims": n, "seeds": seeds,
        "analysis_grid": {"shape": list(geom.shape),
                          "res_arcmin": list(map(float, np.atleast_1d(geom.res_arcmin)))},
        "info": infos, "poisson_s_cut_mjy": s_cut_mjy,
        "elapsed_s": round(time.time() - t0, 2),
    }


def poisson_cut_mjy(cfg: dict, infos: list, sim, pops) -> dict:
    """Flux cut of each population's Poisson template (mJy at its ν_ref): ``poisson.s_cut_mjy``
    for all; else (with subtraction) the lowest over the channels of S/N_min × the mean
    matched-filter flux noise σ_ν divided by the population's mean flux ratio S_ν/S_ref
    (a source is subtracted in a channel where it is detected, so the channel where it is
    easiest to detect sets the cut); else none."""
    if cfg["poisson"]["s_cut_mjy"] is not None:
        return {p.name: float(cfg["poisson"]["s_cut_mjy"]) for p in pops}
    if not cfg["subtract"] or not infos or "sigma_mjy" not in infos[0]:
        return {p.name: None for p in pops}
    chans = {c.name: c.freq_ghz for c in sim.instrument.channels}
    have = [c for c in infos[0]["sigma_mjy"] if c in chans]
    out = {}
    for p in pops:
        w, r = p.ratios([chans[c] for c in have])
        mean_ratio = w @ r
        cuts = [infos[0]["snr_min"] * np.mean([i["sigma_mjy"][c] for i in infos]) / mean_ratio[k]
                for k, c in enumerate(have)]
        out[p.name] = float(min(cuts)) if cuts else None
    return out


def _sem(s) -> np.ndarray:
    """Standard error of the mean over the rows of ``s``; NaN for a single realisation."""
    s = np.asarray(s, float)
    if s.shape[0] < 2:
        return np.full(s.shape[1:], np.nan)
    return s.std(axis=0, ddof=1) / np.sqrt(s.shape[0])


def _crop(native, m, geom):
    if geom.shape == native.shape:
        return np.asarray(m, float)
    return np.clip(geom.harm2map(native.transfer_harm(native.map2harm(m), geom)), 0.0, 1.0)
