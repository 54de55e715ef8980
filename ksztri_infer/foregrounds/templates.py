"""Foreground-bias templates ΔC_L^KK from simulations, per component and estimator.

``docs/foregrounds.md`` ("The flow"). :func:`build_foreground_templates` composes the
steps, top-down:

1. inputs (:mod:`.inputs`): the skies — ``n_sims`` skies of the built-in simulator
   (seeds ``seed … seed + n_sims − 1``) or one written sky (``data``) — and the
   measurement's analysis grid;
2. per-sky residuals: each sky's residual maps per component after the full sky's own
   source subtraction and ILC weights (:mod:`.residuals`), moved to the analysis grid;
   then the filter's spectra;
3. Poisson inputs: the analytic populations of the sub-threshold radio and dusty
   sources, their flux cuts and the mean ILC responses (:mod:`.poisson`);
4. per estimator of the config (legs, hardening): its pair (the measurement's builder,
   :func:`~ksztri_infer.estimator.build.build_estimator_pair`), the ΔC_L^KK of each
   component and of the total, mean field and N0 removed (:mod:`.spectra`), the cross
   terms total − Σ components, the analytic Poisson template through the same
   estimators, and ΔA_kSZ of each against the fiducial kSZ template;
5. the template dict that :func:`~.io.save_foreground_templates` writes.

The residual is noise-free and the same in every split, so the cross-split C^× of a
measurement equals the coadd spectrum computed here. With ``data: {sky, sources, ilc}``
the one realisation is a written, processed sky (the demo's): the template is then that
sky's own foreground bias, with no scatter over skies (errors NaN).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import numpy as np

from .. import __version__
from ..config import as_dict
from ..estimator import EstimatorSpec, build_estimator_pair
from ..measure.kspectra import KPair
from .config import EstimatorEntry, leg_variants, validate_foreground_config
from .inputs import (
    AnalysisGrid,
    FilterInputs,
    ResidualSet,
    SkySet,
    analysis_setup,
    collect_residuals,
    filter_inputs,
    mean_cl_tot,
    open_skies,
    read_cl_tot,
)
from .io import pair_fingerprint
from .poisson import PoissonPopulation, leg_responses, poisson_dclkk
from .spectra import ComponentK, amplitude_weights, component_spectra, cross_terms, delta_amplitudes

__all__ = ["build_foreground_templates", "TemplateInputs", "PoissonInputs", "estimator_pair",
           "estimator_templates", "poisson_inputs", "poisson_cut_mjy", "cl_tot_hash", "filter_record"]


@dataclass(frozen=True)
class PoissonInputs:
    """The analytic Poisson model's inputs: the ``populations`` (none when
    ``poisson.enabled`` is off or the sky has no sources), the channel frequencies, the
    mean ILC responses ``a_legs`` (:func:`~.poisson.leg_responses`), the flux cuts (mJy
    at each population's ν_ref; None: no cut) and, for skies without subtraction, each
    sky's drawn catalogue as a population (``realised[population]``, per sky)."""

    populations: tuple
    freqs: tuple
    a_legs: dict
    s_cut_mjy: dict
    realised: dict

    @property
    def s_cut_jy(self) -> dict:
        return {k: None if v is None else v * 1e-3 for k, v in self.s_cut_mjy.items()}


@dataclass(frozen=True)
class TemplateInputs:
    """What every estimator's templates are made of: the validated config and the
    outputs of the steps before (module doc)."""

    cfg: object
    skies: SkySet
    grid: AnalysisGrid
    filter: FilterInputs
    residuals: ResidualSet
    poisson: PoissonInputs


def build_foreground_templates(config: dict | None = None, progress=None, processes: int = 1) -> dict:
    """Run the whole template construction (module doc) for a raw config (``docs/
    foregrounds.md``, "Configuration"); ``progress(i, n)`` after each sky; ``processes``:
    worker processes for the skies (:func:`~.inputs.collect_residuals`, the same result
    for any number). Returns the template dict that :func:`~.io.save_foreground_templates`
    writes."""
    t0 = time.time()
    cfg = validate_foreground_config(config)
    variants = leg_variants(cfg)
    cl_file = None
    if cfg.filter.cl_tot_file:
        cl_file = read_cl_tot(cfg.filter.cl_tot_file, variants, (cfg.lmin, cfg.lmax))
    skies = open_skies(cfg, variants)
    grid = analysis_setup(cfg, skies)
    residuals = collect_residuals(skies, grid, variants, progress, processes)
    filt = filter_inputs(cfg, grid, mean_cl_tot(residuals, variants) if cl_file is None else cl_file)
    inputs = TemplateInputs(cfg, skies, grid, filt, residuals, poisson_inputs(cfg, skies, residuals))
    estimators, L_centers = {}, None
    for entry in cfg.estimators:
        pair = estimator_pair(entry, inputs)
        estimators[entry.name] = estimator_templates(pair, entry, inputs)
        L_centers = pair.binner.centers
    return {
        "config": as_dict(cfg), "version": __version__, "L_edges": np.asarray(cfg.L_edges, float),
        "L_centers": L_centers, "clkk_fiducial": filt.fiducial, "components": list(residuals.components),
        "estimators": estimators, "cl_tot": filt.cl_tot, "w2": grid.w2, "w4": grid.w4,
        "n_sims": len(skies.seeds), "seeds": list(skies.seeds),
        "analysis_grid": {"shape": list(grid.geometry.shape),
                          "res_arcmin": list(map(float, np.atleast_1d(grid.geometry.res_arcmin)))},
        "info": residuals.info, "poisson_s_cut_mjy": inputs.poisson.s_cut_mjy,
        "elapsed_s": round(time.time() - t0, 2),
    }


def estimator_pair(entry: EstimatorEntry, inputs: TemplateInputs) -> KPair:
    """The KPair of one estimator of the config: the measurement's builder on the
    analysis grid with the filter's spectra."""
    cfg, filt = inputs.cfg, inputs.filter
    spec = EstimatorSpec(cfg.lmin, cfg.lmax, cfg.L_edges[-1], entry.hardening, crop=False)
    est_ab, est_cd = build_estimator_pair(inputs.grid.geometry, spec, entry.legs, filt.cl_tot,
                                          filt.cl_pksz, inputs.grid.fourier_mask, filt.cl_grad)
    return KPair(est_ab, est_cd, entry.legs, cfg.L_edges)


def estimator_templates(pair: KPair, entry: EstimatorEntry, inputs: TemplateInputs) -> dict:
    """One estimator's record: its filter, the ΔC of every component (with ΔA), the cross
    terms, the Poisson templates and the ΔA weights."""
    cfg, grid, skies = inputs.cfg, inputs.grid, inputs.skies
    n_mf = cfg.n_mf if cfg.mean_field == "gaussian" else 0
    components = {}
    for c in inputs.residuals.components:
        ck = ComponentK(pair, grid.w2, grid.w4, cfg.smooth_2d_pixels, mask=grid.mask, n_mf=n_mf,
                        seed=skies.base_seed, name=c)
        components[c] = component_spectra(ck, inputs.residuals.of(c), skies.seeds, cfg.n0_form)
    weights = amplitude_weights(pair)
    for d in components.values():
        d.update(delta_amplitudes(d, inputs.filter.fiducial, weights))
    rec = {"filter": filter_record(pair, cfg, inputs.filter.cl_tot), "hardening": entry.hardening,
           "legs": list(entry.legs), "components": components, "cross_terms": cross_terms(components)}
    rec.update(poisson_terms(pair, inputs.poisson))
    rec["amplitude_weights"] = weights
    return rec


# ------------------------------------------------------------------ Poisson
def poisson_inputs(cfg, skies: SkySet, residuals: ResidualSet) -> PoissonInputs:
    """The Poisson model's inputs (:class:`PoissonInputs`) from the skies' ILC weights
    (their mean per variant) and source-finding numbers."""
    sim = skies.sim
    pops = ()
    if cfg.poisson.enabled:
        pops = tuple(PoissonPopulation.from_simulator(sim, p) for p in ("radio", "dusty") if sim.enabled(p))
    freqs = tuple(c.freq_ghz for c in sim.instrument.channels)
    s_cut_mjy = poisson_cut_mjy(cfg, residuals.info, sim, pops)
    if not pops:
        return PoissonInputs(pops, freqs, {}, s_cut_mjy, {})
    variants = list(residuals.weights[0])
    wmean = {v: np.mean([w[v] for w in residuals.weights], axis=0) for v in variants}
    native = skies.sim.written_geometry()
    realised = {p.name: [PoissonPopulation.from_catalog(sim, p.name, ct[p.name], skies.mask, native)
                         for ct in residuals.catalogs] for p in pops} if residuals.catalogs else {}
    return PoissonInputs(pops, freqs, leg_responses(wmean, list(freqs)), s_cut_mjy, realised)


def poisson_terms(pair: KPair, poisson: PoissonInputs) -> dict:
    """``poisson`` (the analytic ΔC per population) and, for skies without subtraction,
    ``poisson_realised`` (the trispectrum of each sky's drawn catalogue); empty without
    populations."""
    if not poisson.populations:
        return {}
    freqs = list(poisson.freqs)
    out = {"poisson": poisson_dclkk(pair, poisson.a_legs, freqs, list(poisson.populations),
                                    poisson.s_cut_jy)}
    if poisson.realised:
        out["poisson_realised"] = {
            name: np.array([poisson_dclkk(pair, poisson.a_legs, freqs, [cat])[name] for cat in cats])
            for name, cats in poisson.realised.items()}
    return out


def poisson_cut_mjy(cfg, infos: list, sim, pops) -> dict:
    """Flux cut of each population's Poisson template (mJy at its ν_ref): ``poisson.s_cut_mjy``
    for all; else (with subtraction) the lowest over the channels of S/N_min × the mean
    matched-filter flux noise σ_ν divided by the population's mean flux ratio S_ν/S_ref
    (a source is subtracted in a channel where it is detected, so the channel where it is
    easiest to detect sets the cut); else none."""
    if cfg.poisson.s_cut_mjy is not None:
        return {p.name: float(cfg.poisson.s_cut_mjy) for p in pops}
    if not cfg.subtract or not infos or "sigma_mjy" not in infos[0]:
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


# ------------------------------------------------------------------ filter record
def cl_tot_hash(cl_tot: dict, lmin: int, lmax: int) -> str:
    """sha256 (short) of every variant's C^tot on [lmin, lmax] (the filter's power)."""
    h = hashlib.sha256()
    for v in sorted(cl_tot):
        h.update(v.encode())
        h.update(np.ascontiguousarray(np.asarray(cl_tot[v], float)[lmin : lmax + 1]).tobytes())
    return h.hexdigest()[:16]


def filter_record(pair, cfg, cl_tot: dict) -> dict:
    """What identifies the filter of one estimator pair (checked when a template loads);
    ``cfg``: the validated foreground config."""
    used = {v: cl_tot[v] for v in pair.variants}
    return {
        "fingerprint": pair_fingerprint(pair),
        "legs": list(pair.legs),
        "lmin": int(cfg.lmin),
        "lmax": int(cfg.lmax),
        "L_edges": [float(x) for x in cfg.L_edges],
        "fourier_mask": as_dict(cfg.fourier_mask),
        "filter_pksz": cfg.filter.pksz,
        "cl_tot_hash": cl_tot_hash(used, int(cfg.lmin), int(cfg.lmax)),
        "convention": "unit",
    }
