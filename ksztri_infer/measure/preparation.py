"""What a measurement needs before its simulation loops (``docs/measurement.md``): the
validated config, the data on the analysis grid, the estimator pair and the data-tuned
Gaussian simulations (:func:`prepare` → :class:`Setup`), and the spectra the bias terms
derive from them (the injected flat C^ττ of the transfer, the fiducial C^KK of the
covariance simulations, the simulations' model spectra of the semi-analytic RDN0).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..estimator import EstimatorSpec, build_estimator_pair
from ..readers import InputError
from ..theory.filters import filter_pksz
from .config import HARDENING, validate_measure_config
from .inputs import LegData, read_leg_data
from .kspectra import KPair, leg_dtype_for
from .noise_library import NoiseLibrary
from .noise_modulation import estimate_noise_modulation, noise_modulation_from_ivar, read_noise_ivars
from .simsets import GaussianSimSet, measure_split_spectra, theory_split_spectra
from .terms import MonteCarloN0, SemiAnalyticN0

__all__ = [
    "Setup", "prepare", "sim_model_spectra", "covariance_n0_task", "fiducial_clkk", "flat_tautau",
    "binned_spectrum",
]


@dataclass
class Setup:
    """Everything the simulation loops need, built once by :func:`prepare`.

    ``cfg``: the validated ``MeasureConfig``; ``data``: the data on the analysis grid;
    ``pair``: the two estimators and the binning; ``sims``: the data-tuned Gaussian
    simulations; ``cl_pksz``: the filter's C^pkSZ (μK², ℓ-indexed); ``fmask``: the Fourier
    mask (or None); ``w2``, ``w4``: the mask's w_n; ``spectra``: the simulations' target
    split spectra. The loops' tasks take the parts they need (they are what is sent to
    worker processes).
    """

    cfg: object
    data: LegData
    pair: KPair
    sims: GaussianSimSet
    cl_pksz: np.ndarray
    fmask: np.ndarray | None
    w2: float
    w4: float
    spectra: object


#: the one error for ``fourier_mask.enabled`` on CAR inputs (``docs/sphere.md``,
#: "Measurement inputs on CAR"): the mask is a map operation there and its transfer
#: function is not built yet
CAR_FOURIER_MASK = ("config key fourier_mask.enabled: not available yet for CAR (KSZBACK = 'car') "
                    "ILC maps (the Fourier-mode mask is a map operation on the sphere and its transfer "
                    "function is not built); set fourier_mask.enabled: false")


def prepare(maps_dir, mask_path, config=None) -> Setup:
    """Validate the config (a raw mapping, None for the defaults, or a ``MeasureConfig``)
    and the inputs, read the data, build the estimators and the simulations.

    Every input — maps, mask, ``ilc_spectra.npz``, ``ilc.json``, the headers of every
    noise file — is checked before the estimators and simulations are built (one
    InputError naming the file, ``docs/measurement.md``, "Bad input")."""
    cfg = validate_measure_config(config)
    legs = tuple(cfg.legs)
    data = read_leg_data(
        maps_dir,
        list(legs),
        mask_path,
        cfg.lmax,
        float(cfg.L_edges[-1]),
        cfg.band,
        n_splits=4 if cfg.cross_only else 1,
        lmin=cfg.lmin,
        split_spectra=cfg.sims.kind == "theory",
    )
    w2, w4 = data.w(2), data.w(4)
    maps_masked = _maps_masked(cfg.filter.maps_masked, Path(maps_dir), w2)
    noise = _noise_library(cfg, data)
    ivars = None  # the ILC maps' ivar maps (ilc.json: ivar_maps), read and checked before any work
    if cfg.sims.noise_model == "inhomogeneous" and _ilc_has_ivar(Path(maps_dir) / "ilc.json"):
        ivars = read_noise_ivars(maps_dir, data.native, data.variants, data.n_splits)
    geom = data.geometry
    fm = cfg.fourier_mask
    if fm.enabled and getattr(geom, "kernel_form", "cartesian") == "casimir":
        raise ConfigError(CAR_FOURIER_MASK)
    fmask = geom.fourier_mask(fm.lx, fm.ly) if fm.enabled else None
    lmax_grid = int(np.ceil(geom.lmap.max())) + 1
    cl_pksz = filter_pksz(cfg.filter.pksz, lmax_grid)
    pair = _estimator_pair(cfg, data, cl_pksz, fmask)
    if not maps_masked:
        g = data.geometry
        data.splits = {
            v: [g.map2harm(g.harm2map(h) * data.mask) for h in hs] for v, hs in data.splits.items()
        }
    spectra, sims = _simulations(cfg, data, Path(maps_dir), fmask, w2, noise, ivars)
    return Setup(cfg, data, pair, sims, cl_pksz, fmask, w2, w4, spectra)


def _estimator_pair(cfg, data: LegData, cl_pksz, fmask) -> KPair:
    """The K_AB, K_CD pair of the config's legs and hardening, filtered with each leg's
    C^tot (which must reach ℓ = lmax)."""
    cl_grad = None
    if "lensing" in HARDENING[cfg.hardening]:
        from ..sky.cmb import cmb_spectra

        cl_grad = np.array(cmb_spectra().tt_grad)
    cl_tot = {}
    for v, cl in data.cl_tot.items():
        if cl.size < cfg.lmax + 1:
            raise ValueError(f"cl_tot_{v} covers ℓ ≤ {cl.size - 1}, the filter needs ℓ ≤ {cfg.lmax}")
        cl_tot[v] = cl
    legs = tuple(cfg.legs)
    spec = EstimatorSpec(cfg.lmin, cfg.lmax, cfg.L_edges[-1], cfg.hardening, crop=False)
    est_ab, est_cd = build_estimator_pair(data.geometry, spec, legs, cl_tot, cl_pksz, fmask, cl_grad)
    return KPair(est_ab, est_cd, legs, cfg.L_edges, mode_mask=None, leg_dtype=leg_dtype_for(data.geometry))


def _noise_library(cfg, data: LegData) -> NoiseLibrary | None:
    """The noise files of ``sims.noise_files`` (None without), every one that the loops
    will read checked — it exists, its header gives the data's geometry — before any work:
    files 0 … n_rdn0 for the mean-field/RDN0 loop (index i and its MCN0 partner i + 1),
    then n_cov for the covariance."""
    sc = cfg.sims
    if not sc.noise_files:
        return None
    lib = NoiseLibrary(sc.noise_files, data.native, data.geometry, data.variants, data.n_splits)
    lib.check(sc.n_rdn0 + 1 + sc.n_cov)
    return lib


def _simulations(cfg, data: LegData, maps_dir: Path, fmask, w2: float, noise: NoiseLibrary | None = None,
                 ivars: dict | None = None):
    """(target split spectra, the Gaussian simulation set "gauss") of ``sims.*``; ``noise``:
    the checked noise files (:func:`_noise_library`) or None; ``ivars``: the ILC maps' ivar
    maps (the inhomogeneous noise's rms) or None."""
    geom = data.geometry
    sc = cfg.sims
    if sc.kind == "theory":
        spectra = theory_split_spectra(
            maps_dir / "ilc_spectra.npz", data.variants, data.n_splits, int(np.ceil(geom.lmap.max()))
        )
    else:
        spectra = measure_split_spectra(geom, data.splits, w2, sc.smooth_window, mode_mask=fmask)
    noise_rms = None
    if ivars is not None:
        noise_rms = noise_modulation_from_ivar(data.native, geom, ivars, data.mask, sc.noise_fwhm_arcmin)
    elif sc.noise_model == "inhomogeneous":
        noise_rms = estimate_noise_modulation(geom, data.splits, data.mask, sc.noise_fwhm_arcmin)
    sims = GaussianSimSet(
        "gauss", geom, data.mask, spectra, sc.seed, sc.n_calibration, sc.smooth_window, fmask,
        noise_rms=noise_rms,
    )
    if noise is not None:
        sims = sims.with_noise_files("gauss", noise, 0, 1)
    return spectra, sims


def _maps_masked(setting, maps_dir: Path, w2_mask: float) -> bool:
    """Whether the ILC maps already carry the mask: the setting, or (``auto``) what
    ``ILC/ilc.json`` says — its w2 is the mask's (masked) or 1 (no mask was applied);
    without ilc.json the maps are taken as masked."""
    if setting != "auto":
        return bool(setting)
    w2_ilc = _ilc_w2(maps_dir / "ilc.json")
    if w2_ilc is None:
        return True
    if abs(w2_ilc - w2_mask) < 2e-3 * w2_mask:
        return True
    if abs(w2_ilc - 1.0) < 1e-9:
        return False
    raise ValueError(f"the ILC maps in {maps_dir} were masked with another mask (w2 {w2_ilc:.4f}, "
                     f"the given mask has w2 {w2_mask:.4f}); set filter.maps_masked to override")


def _ilc_has_ivar(info: Path) -> bool:
    """Whether ``ILC/ilc.json`` lists ivar maps of the ILC maps (``ksztri ilc`` with
    ``survey.ivar``; ``docs/measurement.md``, "Inhomogeneous noise")."""
    if not info.is_file():
        return False
    try:
        return bool(json.loads(info.read_text()).get("ivar_maps"))
    except (OSError, ValueError, AttributeError):
        return False  # a damaged record is refused by _ilc_w2 with its own message


def _ilc_w2(info: Path) -> float | None:
    """The mask's w2 recorded in ``ILC/ilc.json`` (1 when it records none), None without
    the file; InputError naming it when it is not a JSON object with a positive number."""
    if not info.is_file():
        return None
    try:
        record = json.loads(info.read_text())
    except (OSError, ValueError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise InputError(f"{info} is not valid JSON ({' '.join(str(exc).split())[:120]})") from None
    if not isinstance(record, dict):
        raise InputError(f"{info} must hold a JSON object, got {type(record).__name__}")
    w2 = record.get("w2", 1.0)
    if isinstance(w2, bool) or not isinstance(w2, (int, float)) or not np.isfinite(w2) or w2 <= 0:
        raise InputError(f"{info}: w2 must be a positive number, got {w2!r}")
    return float(w2)


def flat_tautau(setup: Setup) -> tuple[np.ndarray, float]:
    """Flat injected C^ττ band-limited to 1.5 L_max at the level where rms τ equals
    ``transfer.max_tau_rms``; returns (ℓ-indexed C^ττ, its level). rms² = ∫ C^ττ = level ·
    ``geom.integrate`` of the band's indicator: on the flat grid n_modes / area (computed
    so, as before), on the sphere Σ_{1≤ℓ≤1.5 L_max} (2ℓ+1)/4π (``docs/sphere.md``)."""
    geom = setup.data.geometry
    lcut = 1.5 * setup.cfg.L_edges[-1]
    band = (geom.lmap <= lcut) & (geom.lmap > 0)
    if getattr(geom, "kernel_form", "cartesian") == "casimir":  # Σ_ℓ (2ℓ+1)/4π over the band
        level = setup.cfg.transfer.max_tau_rms ** 2 / float(geom.integrate(band.astype(float)))
    else:  # the flat arithmetic as before (area / number of modes)
        n_modes = float(np.sum(geom.multiplicity[band]))
        level = setup.cfg.transfer.max_tau_rms ** 2 * geom.area / n_modes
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


def binned_spectrum(pair: KPair, cl) -> np.ndarray:
    """An ℓ-indexed spectrum put on the 2D grid and averaged in the pair's L bins."""
    return pair.binner.bin(pair.work.spectrum_on_grid(cl))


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
                if setup.cfg.cross_only:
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
    kind = cfg.covariance.n0
    if kind == "semi_analytic":
        model = sim_model_spectra(setup) if model is None else model
        return SemiAnalyticN0(model, setup.w2, setup.w4, cfg.cross_only, cfg.rdn0.smooth_2d_pixels)
    if kind == "monte_carlo":
        return MonteCarloN0(setup.sims.with_gaussian_noise("cov_rdn0"), cfg.sims.n_rdn0_cov)
    return None
