"""``ksztri measure``: ILC split maps → debiased C_L^KK with every bias term and a covariance.

    C_L^KK = [ C[K̂_AB − K̄₁, K̂_CD − K̄₂] − RDN0_L (− N1_L, hardened) ] / (w4 T_L)

(``docs/measurement.md``). Steps, each streamed one simulation at a time through the
result cache (resumable; ``OUT/cache``): read and crop the data (:mod:`.inputs`); tune
Gaussian simulations to the data (:mod:`.simsets`); mean field, MCN0 and RDN0 from
simulation pairs; the transfer T_L from simulations carrying an injected patchy-kSZ
field of known C^ττ; MC-N1 from lensed pairs (hardened estimators); the covariance from
simulations carrying the fiducial kSZ, debiased with MCN0 or (``covariance.n0``) each
with its own realisation-dependent N0. The semi-analytic RDN0 is computed alongside for
comparison.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..conventions import check_convention
from ..estimator import EstimatorSpec, build_estimator_pair
from ..flatsky.masks import fourier_mask as make_fourier_mask
from ..flatsky.spectra import spectrum_to_grid
from ..parallel import run_indices
from ..theory.filters import filter_pksz
from .cache import ResultCache
from .config import HARDENING, validate_measure_config
from .inputs import LegData, read_leg_data
from .kspectra import KPair
from .noise_library import NoiseLibrary
from .noise_modulation import estimate_noise_modulation
from .semianalytic import semi_analytic_rdn0
from .simsets import GaussianSimSet, LensingPairSet, measure_split_spectra, theory_split_spectra
from .terms import (
    LensingN1,
    MeanField,
    MeanFieldSubtractedSpectrum,
    MonteCarloN0,
    SemiAnalyticN0,
    SimTerms,
    TransferInjection,
)

__all__ = ["Measurement", "prepare", "run_measurement", "sim_model_spectra", "covariance_n0_task"]


@dataclass
class Setup:
    """Everything the simulation loops need, built once (picklable)."""

    cfg: dict
    data: LegData
    pair: KPair
    sims: GaussianSimSet
    cl_pksz: np.ndarray
    fmask: np.ndarray | None
    w2: float
    w4: float
    spectra: object


def prepare(maps_dir, mask_path, config: dict | None = None) -> Setup:
    """Validate the config and inputs, read the data, build estimators and simulations."""
    cfg = validate_measure_config(config)
    A, B, C, D = cfg["legs"]
    Lmax = float(cfg["L_edges"][-1])
    data = read_leg_data(
        maps_dir,
        [A, B, C, D],
        mask_path,
        cfg["lmax"],
        Lmax,
        cfg["band"],
        n_splits=4 if cfg["cross_only"] else 1,
    )
    geom = data.geometry
    fm = cfg["fourier_mask"]
    fmask = make_fourier_mask(geom, fm["lx"], fm["ly"]) if fm["enabled"] else None
    lmax_grid = int(np.ceil(geom.lmap.max())) + 1
    cl_pksz = filter_pksz(cfg["filter"]["pksz"], lmax_grid)
    cl_grad = None
    if "lensing" in HARDENING[cfg["hardening"]]:
        from ..sky.cmb import cmb_spectra

        cl_grad = np.array(cmb_spectra().tt_grad)
    cl_tot = {}
    for v, cl in data.cl_tot.items():
        if cl.size < cfg["lmax"] + 1:
            raise ValueError(f"cl_tot_{v} covers ℓ ≤ {cl.size - 1}, the filter needs ℓ ≤ {cfg['lmax']}")
        cl_tot[v] = cl
    spec = EstimatorSpec(cfg["lmin"], cfg["lmax"], cfg["L_edges"][-1], cfg["hardening"], crop=False)
    est_ab, est_cd = build_estimator_pair(geom, spec, (A, B, C, D), cl_tot, cl_pksz, fmask, cl_grad)
    pair = KPair(est_ab, est_cd, (A, B, C, D), cfg["L_edges"], mode_mask=None)
    w2, w4 = data.w(2), data.w(4)
    if not _maps_masked(cfg["filter"]["maps_masked"], Path(maps_dir), w2):
        g = data.geometry
        data.splits = {
            v: [g.map2harm(g.harm2map(h) * data.mask) for h in hs] for v, hs in data.splits.items()
        }
    if cfg["sims"]["kind"] == "theory":
        spectra = theory_split_spectra(
            Path(maps_dir) / "ilc_spectra.npz", data.variants, data.n_splits, int(np.ceil(geom.lmap.max()))
        )
    else:
        spectra = measure_split_spectra(geom, data.splits, w2, cfg["sims"]["smooth_window"], mode_mask=fmask)
    noise_rms = None
    if cfg["sims"]["noise_model"] == "inhomogeneous":
        noise_rms = estimate_noise_modulation(geom, data.splits, data.mask, cfg["sims"]["noise_fwhm_arcmin"])
    sims = GaussianSimSet(
        "gauss",
        geom,
        data.mask,
        spectra,
        cfg["sims"]["seed"],
        cfg["sims"]["n_calibration"],
        cfg["sims"]["smooth_window"],
        fmask,
        noise_rms=noise_rms,
    )
    if cfg["sims"]["noise_files"]:
        lib = NoiseLibrary(cfg["sims"]["noise_files"], data.native, geom, data.variants, data.n_splits)
        # files 0 … n_rdn0 for the mean-field/RDN0 loop (index i and its MCN0 partner i + 1),
        # then n_cov for the covariance
        lib.check(cfg["sims"]["n_rdn0"] + 1 + cfg["sims"]["n_cov"])
        sims = sims.with_noise_files("gauss", lib, 0, 1)
    return Setup(cfg, data, pair, sims, cl_pksz, fmask, w2, w4, spectra)


def _maps_masked(setting, maps_dir: Path, w2_mask: float) -> bool:
    """Whether the ILC maps already carry the mask: the setting, or (``auto``) what
    ``ILC/ilc.json`` says — its w2 is the mask's (masked) or 1 (no mask was applied);
    without ilc.json the maps are taken as masked."""
    if setting != "auto":
        return bool(setting)
    info = maps_dir / "ilc.json"
    if not info.is_file():
        return True
    w2_ilc = float(json.loads(info.read_text()).get("w2", 1.0))
    if abs(w2_ilc - w2_mask) < 2e-3 * w2_mask:
        return True
    if abs(w2_ilc - 1.0) < 1e-9:
        return False
    raise ValueError(f"the ILC maps in {maps_dir} were masked with another mask (w2 {w2_ilc:.4f}, "
                     f"the given mask has w2 {w2_mask:.4f}); set filter.maps_masked to override")


def _records(cache: ResultCache, n: int) -> list:
    return [cache.load(i) for i in range(n)]


def _flat_tautau(setup: Setup) -> tuple[np.ndarray, float]:
    """Flat injected C^ττ band-limited to 1.5 L_max at the level where rms τ equals
    ``transfer.max_tau_rms``; returns (ℓ-indexed C^ττ, its level)."""
    t = setup.cfg["transfer"]
    geom = setup.data.geometry
    lcut = 1.5 * setup.cfg["L_edges"][-1]
    n_modes = float(np.sum(geom.multiplicity[(geom.lmap <= lcut) & (geom.lmap > 0)]))
    level = t["max_tau_rms"] ** 2 * geom.area / n_modes
    cl = np.zeros(int(np.ceil(geom.lmap.max())) + 2)
    cl[1 : int(lcut) + 1] = level
    return cl, level


def fiducial_clkk(n: int, l_top: int | None = None) -> np.ndarray:
    """The fiducial C_L^KK template (unit convention) on integer L = 0 … n−1, zero below
    L = 2 and above ``l_top`` (default: the template's last L), clipped at ≥ 0 — the C^ττ
    of a patchy-kSZ field whose C^KK is the fiducial one."""
    from ..theory.templates import fiducial_template

    t = fiducial_template()
    top = min(n - 1, int(np.max(t.L)) if l_top is None else int(l_top))
    ell = np.arange(n, dtype=float)
    cl = np.zeros(n)
    cl[2 : top + 1] = np.clip(t.at(ell[2 : top + 1]), 0.0, None)
    return cl


def _binned_spectrum(pair: KPair, cl) -> np.ndarray:
    return pair.binner.bin(spectrum_to_grid(cl, pair.work.lmap))


def sim_model_spectra(setup: Setup) -> dict:
    """The simulations' model spectra ``{(a, b): ℓ-indexed}`` of the leg variants that the
    semi-analytic RDN0 pairs with the measured 2D powers: the signal (cross-split
    estimator) or the coadd's total power, signal plus the mean noise over m²."""
    model = {}
    vs = setup.pair.variants
    sp = setup.spectra
    for a, va in enumerate(sp.variants):
        for b, vb in enumerate(sp.variants):
            if va in vs and vb in vs:
                sig = sp.signal[a, b]
                if setup.cfg["cross_only"]:
                    model[(va, vb)] = sig
                else:
                    m = len(sp.noise)
                    model[(va, vb)] = sig + sum(n[a, b] for n in sp.noise) / m**2
    return model


def covariance_n0_task(setup: Setup, model: dict | None = None):
    """The per-realisation N0 of the covariance simulations (``covariance.n0``):
    :class:`~.terms.SemiAnalyticN0`, :class:`~.terms.MonteCarloN0` (pairs from a set
    "cov_rdn0" of Gaussian simulations with the data's model, independent of the
    covariance simulations and of the mean-field/RDN0 ones), or None for the common MCN0."""
    cfg = setup.cfg
    kind = cfg["covariance"]["n0"]
    if kind == "semi_analytic":
        model = sim_model_spectra(setup) if model is None else model
        return SemiAnalyticN0(
            model, setup.w2, setup.w4, cfg["cross_only"], cfg["rdn0"]["smooth_2d_pixels"]
        )
    if kind == "monte_carlo":
        return MonteCarloN0(setup.sims.with_gaussian_noise("cov_rdn0"), cfg["sims"]["n_rdn0_cov"])
    return None


def run_measurement(
    maps_dir,
    mask_path,
    out_dir,
    config: dict | None = None,
    progress: bool = False,
    setup: Setup | None = None,
) -> dict:
    """Run the whole measurement (module doc); returns the ``measurement.json`` content."""
    t0 = time.time()
    setup = prepare(maps_dir, mask_path, config) if setup is None else setup
    cfg, pair, data = setup.cfg, setup.pair, setup.data
    ex = dict(executor=cfg["executor"]["kind"], processes=cfg["executor"]["processes"], progress=progress)
    out_dir = Path(out_dir)
    cache_root = out_dir / "cache"
    fps = {"ab": pair.est["ab"].fingerprint(), "cd": pair.est["cd"].fingerprint()}
    base_key = {"est": fps, "legs": list(pair.legs), "L_edges": list(cfg["L_edges"]), "version": __version__}
    cross_only = cfg["cross_only"]
    kind = "cross" if cross_only else "auto"
    nr = cfg["sims"]["n_rdn0"]

    # ---- mean field, MCN0, RDN0
    fdata = pair.filter(data.splits, "data")
    c_sims = ResultCache(
        cache_root,
        "sims",
        {**base_key, "sims": setup.sims.fingerprint(), "data": data.checksum, "mcn0_partner": "idx+1"},
    )
    run_indices(SimTerms(pair, setup.sims, c_sims, fdata), range(nr), desc="mean field / RDN0", **ex)
    recs = _records(c_sims, nr)
    mf = MeanField(pair, recs)
    mcn0 = {k: np.mean([r[f"mcn0_{k}"] for r in recs], axis=0) for k in ("cross", "auto")}
    rdn0 = {k: np.mean([r[f"rdn0_{k}"] for r in recs], axis=0) for k in ("cross", "auto")}
    spec = mf.spectra(fdata)

    # ---- semi-analytic RDN0 (for comparison, or in use)
    model = sim_model_spectra(setup)
    rdn0_sa = semi_analytic_rdn0(
        pair, data.splits, model, setup.w2, setup.w4, cross_only, cfg["rdn0"]["smooth_2d_pixels"]
    )
    use = cfg["rdn0"]["use"]
    n0_used = {"mc": rdn0[kind], "semi_analytic": rdn0_sa, "mcn0": mcn0[kind]}[use]

    # ---- transfer from injection simulations
    transfer = np.ones(pair.binner.nbins)
    inj = None
    if cfg["transfer"]["enabled"] and cfg["sims"]["n_transfer"] > 0:
        cl_tt, level = _flat_tautau(setup)
        task = TransferInjection(
            pair, data.geometry, data.mask, setup.cl_pksz, cl_tt, cfg["sims"]["seed"], None
        )
        task.cache = ResultCache(cache_root, "transfer", {**base_key, "sims": task.fingerprint()})
        nt = cfg["sims"]["n_transfer"]
        run_indices(task, range(nt), desc="transfer", **ex)
        resp = np.array([r["response"] for r in _records(task.cache, nt)]) / (
            setup.w4 * _binned_spectrum(pair, cl_tt)
        )
        transfer = resp.mean(axis=0)
        inj = {
            "level": level,
            "raw": resp,
            "transfer_err": resp.std(axis=0, ddof=1) / np.sqrt(nt)
            if nt > 1
            else np.full(transfer.size, np.nan),
        }

    # ---- MC-N1 (hardened estimators)
    n1 = None
    if cfg["hardening"] != "none" and cfg["sims"]["n_n1"] > 0:
        from ..sky.cmb import cmb_spectra

        cs = cmb_spectra()
        lens = LensingPairSet(
            "n1",
            data.geometry,
            data.mask,
            np.array(cs.tt_unlensed),
            np.array(cs.pp),
            pair.variants,
            cfg["sims"]["seed"],
        )
        c_n1 = ResultCache(cache_root, "n1", {**base_key, "sims": lens.fingerprint()})
        nn = cfg["sims"]["n_n1"]
        run_indices(LensingN1(pair, lens, c_n1), range(nn), desc="N1", **ex)
        n1 = np.mean([r["n1"] for r in _records(c_n1, nn)], axis=0)
    n1_used = np.zeros(pair.binner.nbins) if n1 is None else n1

    # ---- covariance
    n_cl = int(np.ceil(data.geometry.lmap.max())) + 2
    cl_cov = fiducial_clkk(n_cl) if cfg["covariance"]["signal"] == "fiducial" else None
    s_cov = setup.sims.with_ksz("cov", setup.cl_pksz, cl_cov) if cl_cov is not None else None
    if s_cov is None:
        s_cov = setup.sims.with_ksz("cov", None, None)
    if setup.sims.noise_library is not None:
        s_cov = s_cov.with_noise_files("cov", setup.sims.noise_library, nr + 1, 1)
    cov_n0 = cfg["covariance"]["n0"]
    n0_task = covariance_n0_task(setup, model)
    cov_key = {**base_key, "sims": s_cov.fingerprint(), "mf": c_sims.hash}
    if n0_task is not None:  # the default (MCN0) keeps the key, and so the cache, it always had
        cov_key["n0"] = n0_task.key()
    c_cov = ResultCache(cache_root, "covariance", cov_key)
    nc = cfg["sims"]["n_cov"]
    run_indices(MeanFieldSubtractedSpectrum(mf, s_cov, c_cov, n0_task), range(nc), desc="covariance", **ex)
    recs_cov = _records(c_cov, nc)
    cov_raw = np.array([r[kind] for r in recs_cov])
    norm = setup.w4 * transfer
    # each covariance simulation debiased with the common MCN0, or with its own RDN0
    n0_cov = mcn0[kind] if n0_task is None else np.array([r[f"rdn0_{kind}"] for r in recs_cov])
    cov_debiased = (cov_raw - n0_cov - n1_used) / norm
    cov = np.cov(cov_debiased, rowvar=False)

    clkk_raw = spec[kind]
    clkk = (clkk_raw - n0_used - n1_used) / norm
    convention = check_convention(cfg["convention"])
    factor = _convention_factor(pair, convention)
    result = {
        "L_edges": list(map(float, cfg["L_edges"])),
        "L_centers": list(map(float, pair.binner.centers)),
        "clkk": _l(clkk * factor),
        "clkk_err": _l(np.sqrt(np.diag(cov)) * factor),
        "cov": [_l(row) for row in cov * np.outer(factor, factor)],
        "clkk_raw": _l(clkk_raw),
        "meanfield_correction": _l(spec[f"{kind}_nomf"] - spec[kind]),
        "rdn0": _l(rdn0[kind]),
        "rdn0_semi_analytic": _l(rdn0_sa),
        "mcn0": _l(mcn0[kind]),
        "n1": None if n1 is None else _l(n1),
        "w4": float(setup.w4),
        "w2": float(setup.w2),
        "transfer": _l(transfer),
        "transfer_err": None if inj is None else _l(inj["transfer_err"]),
        "estimator": pair.est["ab"].kind,
        "hardening": cfg["hardening"],
        "legs": list(pair.legs),
        "cross_only": cross_only,
        "rdn0_used": use,
        "covariance_n0": cov_n0,
        "n_sims": int(nc),
        "n_sims_terms": {
            "rdn0": nr,
            "covariance": nc,
            "covariance_rdn0": cfg["sims"]["n_rdn0_cov"] if cov_n0 == "monte_carlo" else 0,
            "transfer": cfg["sims"]["n_transfer"] if inj else 0,
            "n1": cfg["sims"]["n_n1"] if n1 is not None else 0,
        },
        "convention": convention,
        "fingerprint": fps["ab"] if fps["ab"] == fps["cd"] else f"{fps['ab']}+{fps['cd']}",
        "analysis_grid": {
            "shape": list(data.geometry.shape),
            "res_arcmin": list(map(float, np.atleast_1d(data.geometry.res_arcmin))),
        },
        "data_checksum": data.checksum,
        "config": cfg,
        "version": __version__,
        "elapsed_s": round(time.time() - t0, 2),
    }
    arrays = {
        "cov_sims_debiased": cov_debiased,
        "mcn0_sims": np.array([r[f"mcn0_{kind}"] for r in recs]),
        "rdn0_sims": np.array([r[f"rdn0_{kind}"] for r in recs]),
        "clkk_raw_other": spec["auto" if cross_only else "cross"],
        "rdn0_other": rdn0["auto" if cross_only else "cross"],
    }
    if n0_task is not None:
        arrays["cov_sims_raw"] = cov_raw
        arrays["cov_rdn0_sims"] = n0_cov
    if inj is not None:
        arrays["transfer_sims_raw"] = inj["raw"]
    return {"measurement": result, "arrays": arrays}


def _convention_factor(pair: KPair, convention: str) -> np.ndarray:
    """Binned c_L² converting the unit-convention C^KK to ``convention``."""
    if convention == "unit":
        return np.ones(pair.binner.nbins)
    est = pair.est["ab"]
    k = est.primary if hasattr(est, "primary") else est
    c = k.convention_factor(convention)
    return pair.binner.bin(c**2)


def _l(a) -> list:
    return [None if not np.isfinite(x) else float(x) for x in np.asarray(a, dtype=float)]


Measurement = dict
