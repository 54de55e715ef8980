"""The forecast's validation against the map-level pipeline: the configuration, the Fisher
prediction and the comparison (``docs/forecast.md``, "Validation").

Skies of 200² 2′ pixels, 4 splits of ``NOISE`` μK·arcmin white noise, a signal common to
the splits and a patchy-kSZ modulation g·sqrt(1+τ) of known, flat C^ττ (``AMP`` for
L < 700) with u² = ``BOOST`` × the flat filter C^pkSZ, are measured with the full pipeline
(``scripts/validate_forecast.py``, ``tests/test_forecast_validation.py``: mean field,
RDN0, transfer, simulated covariance). :func:`fisher_prediction` gives the Fisher σ(A)
and the Gaussian σ per bin of the same configuration (the forecast's analytic N0 /
cross-split variance on the same grid, mode counts of the apodised patch);
:func:`summarise` compares them with the measured C^KK of every sky. Spectra μK²,
ℓ-indexed; C^KK dimensionless (unit convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimator import EstimatorSpec, build_k_estimator
from ..flatsky import Binner, FlatSkyGeometry, fourier_mask, patch_mask, wn
from ..theory.filters import filter_pksz
from .noise import gaussian_covariance, kk_noise

__all__ = ["SHAPE", "RES", "M", "NOISE", "BOOST", "AMP", "LMIN", "LMAX", "EDGES",
           "measurement_config", "validation_spectra", "Prediction", "fisher_prediction", "summarise"]

SHAPE, RES, M, NOISE = (200, 200), 2.0, 4, 5.0
BOOST, AMP = 30.0, 1.0e-6
LMIN, LMAX = 2000, 3500
EDGES = [150.0, 300.0, 450.0, 600.0]


def measurement_config(n_transfer: int = 4, n_cov: int = 16, fourier_mask_on: bool = True) -> dict:
    """The measurement config of every validation sky (``docs/measurement.md``)."""
    return {"lmin": LMIN, "lmax": LMAX, "L_edges": list(EDGES), "filter": {"pksz": "flat"},
            "sims": {"n_rdn0": 8, "n_cov": n_cov, "n_transfer": n_transfer, "n_n1": 0},
            "covariance": {"signal": "none"}, "fourier_mask": {"enabled": fourier_mask_on}}


def validation_spectra(cl_signal: np.ndarray):
    """(C^pkSZ of the modulated field, C^ττ, the signal common to the splits) from a
    CMB-like ``cl_signal`` (scaled by 0.02), ℓ ≤ 9000."""
    ell = np.arange(9001.0)
    cl_pksz = filter_pksz("flat", 9000) * BOOST
    cl_tt = np.where((ell > 0) & (ell < 700), AMP, 0.0)
    cl_sig = 0.02 * cl_signal
    return cl_pksz, cl_tt, cl_sig


@dataclass(frozen=True)
class Prediction:
    """The Fisher side of the validation: σ_Fisher(A), the Gaussian σ per bin with and
    without the signal, the injected C^KK template and the mode counts / N0 behind them."""

    sigma_a: float
    sigma_gauss: np.ndarray
    sigma_gauss_noise_only: np.ndarray
    template: np.ndarray
    info: dict


def fisher_prediction(cl_signal: np.ndarray, noise_split: np.ndarray, fmask_on: bool = True) -> Prediction:
    """The Fisher prediction for the validation skies (``cl_signal`` as in
    :func:`validation_spectra`, ``noise_split`` one split's noise C_ℓ, μK²)."""
    cl_pksz, cl_tt, cl_sig = validation_spectra(cl_signal)
    g = FlatSkyGeometry(SHAPE, RES)
    common = cl_sig + cl_pksz
    nsplit = noise_split
    cl_tot = common + nsplit / M
    cl_tot[0] = cl_tot[1]
    fm = fourier_mask(g, 90.0, 50.0) if fmask_on else None
    spec = EstimatorSpec(LMIN, LMAX, EDGES[-1], crop=True)
    est = build_k_estimator(g, spec, filter_pksz("flat", 9000), cl_tot, fourier_mask=fm)
    binner = Binner(g, np.array(EDGES))
    mask = patch_mask(g, 40.0, 10.0)
    f_eff = wn(mask, 4) ** 2 / wn(mask, 8)  # K carries the mask squared
    nmodes = binner.counts * f_eff
    t = np.full(len(EDGES) - 1, AMP * BOOST**2)
    v_sig, n0, _ = kk_noise(est, common, nsplit, M, EDGES, t, "cross_split", bin_fn=binner.bin)
    v_0, _, _ = kk_noise(est, common, nsplit, M, EDGES, 0 * t, "cross_split", bin_fn=binner.bin)
    cov = gaussian_covariance(v_sig, nmodes)
    sigma_a = 1 / np.sqrt(t @ np.linalg.solve(cov, t))
    return Prediction(float(sigma_a), np.sqrt(np.diag(cov)),
                      np.sqrt(np.diag(gaussian_covariance(v_0, nmodes))), t,
                      dict(f_eff=float(f_eff), n_modes=nmodes.tolist(), n0_eff=n0.tolist()))


def summarise(rows, pred: Prediction, n_cov: int) -> dict:
    """Compare the measured skies with the prediction.

    ``rows``: per sky (C^KK_b, its simulated covariance from ``n_cov`` simulations, the
    transfer T_b) of the pipeline. The amplitude of each sky is fitted by GLS with its own
    covariance (Hartlap-corrected) and with the Gaussian one; their scatter, the sky-to-sky
    σ per bin and the mean simulated σ are set against the Fisher numbers.
    """
    sigma_f, sig_gauss, sig_gauss0, t = (pred.sigma_a, pred.sigma_gauss,
                                         pred.sigma_gauss_noise_only, pred.template)
    nb = len(t)
    fits = []
    for c, cov, _ in rows:
        icov = np.linalg.inv(cov) * (n_cov - nb - 2) / (n_cov - 1)
        fits.append(t @ icov @ c / (t @ icov @ t))
    fits = np.array(fits)
    clkk = np.array([r[0] for r in rows])
    sim_sig = np.sqrt(np.mean([np.diag(r[1]) for r in rows], axis=0))
    transfer = np.mean([r[2] for r in rows], axis=0)
    n = len(rows)
    # optimal-weight amplitude with the Gaussian covariance (the Fisher estimator itself)
    icg = np.diag(1 / sig_gauss**2)
    fits_g = clkk @ icg @ t / (t @ icg @ t)
    emp = np.cov(clkk, rowvar=False)
    d = np.sqrt(np.diag(emp))
    return {
        "n_skies": n,
        "sky_to_sky_correlation": (emp / np.outer(d, d)).tolist(),
        "sigma_A_with_sky_to_sky_cov": float(1 / np.sqrt(t @ np.linalg.solve(emp, t))),
        "sigma_A_with_sky_to_sky_diagonal": float(1 / np.sqrt(np.sum(t**2 / d**2))),
        "fisher_sigma_A": sigma_f,
        "scatter_A_pipeline_cov": float(np.std(fits, ddof=1)),
        "scatter_A_gaussian_weights": float(np.std(fits_g, ddof=1)),
        "mean_A": float(np.mean(fits)),
        "ratio_scatter_to_fisher": float(np.std(fits, ddof=1) / sigma_f),
        "ratio_error_from_n": float(1 / np.sqrt(2 * (n - 1))),
        "gaussian_sigma_per_bin_with_signal": sig_gauss.tolist(),
        "sky_to_sky_sigma_per_bin": np.std(clkk, axis=0, ddof=1).tolist(),
        "ratio_sky_to_gaussian": (np.std(clkk, axis=0, ddof=1) / sig_gauss).tolist(),
        "gaussian_sigma_per_bin_noise_only": sig_gauss0.tolist(),
        "pipeline_sim_sigma_per_bin": sim_sig.tolist(),
        "ratio_pipeline_sim_to_gaussian_noise_only": (sim_sig / sig_gauss0).tolist(),
        "mean_transfer": transfer.tolist(),
        "info": pred.info,
    }
