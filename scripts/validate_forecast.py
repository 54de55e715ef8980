#!/usr/bin/env python
"""Fisher forecast vs the map-level pipeline (``docs/forecast.md``, "Validation").

Draws N Gaussian split skies carrying a patchy-kSZ modulation g·sqrt(1+τ) of known C^ττ
(``tests/measure_helpers.make_ilc_dir``), runs the full measurement
(``ksztri_infer.measure.pipeline.run_measurement``: mean field, RDN0, transfer, simulated
covariance) on each, fits the amplitude of the injected C^KK by GLS with the pipeline's own
covariance, and compares

* the scatter of the fitted amplitude with the Fisher σ(A) of the same configuration
  (the package's analytic N0 / cross-split variance and Gaussian covariance);
* per bin, the Gaussian covariance with the sky-to-sky variance of C^KK and with the mean
  of the pipeline's simulated covariances.

Run from the repository root: ``python scripts/validate_forecast.py --n 200 --out v.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from measure_helpers import make_ilc_dir, noise_cl, signal_cl

from ksztri_infer.estimator import KEstimator
from ksztri_infer.flatsky import Binner, FlatSkyGeometry, fourier_mask, patch_mask, wn
from ksztri_infer.forecast.noise import gaussian_covariance, kk_noise
from ksztri_infer.measure.pipeline import run_measurement
from ksztri_infer.theory.filters import filter_pksz

SHAPE, RES, M, NOISE = (200, 200), 2.0, 4, 5.0
BOOST, AMP = 30.0, 1.0e-6
EDGES = [150.0, 300.0, 450.0, 600.0]
CFG = {"lmin": 2000, "lmax": 3500, "L_edges": EDGES, "filter": {"pksz": "flat"},
       "sims": {"n_rdn0": 8, "n_cov": 16, "n_transfer": 4, "n_n1": 0},
       "covariance": {"signal": "none"}, "fourier_mask": {"enabled": True}}


def spectra():
    ell = np.arange(9001.0)
    cl_pksz = filter_pksz("flat", 9000) * BOOST
    cl_tt = np.where((ell > 0) & (ell < 700), AMP, 0.0)
    cl_sig = 0.02 * signal_cl()
    return cl_pksz, cl_tt, cl_sig


def fisher_prediction(fmask_on=True):
    """(σ_Fisher(A), Gaussian σ per bin with and without the signal) for the configuration."""
    cl_pksz, cl_tt, cl_sig = spectra()
    g = FlatSkyGeometry(SHAPE, RES)
    common = cl_sig + cl_pksz
    nsplit = noise_cl(NOISE)
    cl_tot = common + nsplit / M
    cl_tot[0] = cl_tot[1]
    fm = fourier_mask(g, 90.0, 50.0) if fmask_on else None
    est = KEstimator(g, filter_pksz("flat", 9000), cl_tot, CFG["lmin"], CFG["lmax"],
                     Lmax=EDGES[-1], fourier_mask=fm)
    binner = Binner(g, np.array(EDGES))
    mask = patch_mask(g, 40.0, 10.0)
    f_eff = wn(mask, 4) ** 2 / wn(mask, 8)  # K carries the mask squared
    nmodes = binner.counts * f_eff
    t = np.full(len(EDGES) - 1, AMP * BOOST**2)
    v_sig, n0, _ = kk_noise(est, common, nsplit, M, EDGES, t, "cross_split", bin_fn=binner.bin)
    v_0, _, _ = kk_noise(est, common, nsplit, M, EDGES, 0 * t, "cross_split", bin_fn=binner.bin)
    cov = gaussian_covariance(v_sig, nmodes)
    sigma_a = 1 / np.sqrt(t @ np.linalg.solve(cov, t))
    return (float(sigma_a), np.sqrt(np.diag(cov)), np.sqrt(np.diag(gaussian_covariance(v_0, nmodes))),
            t, dict(f_eff=float(f_eff), n_modes=nmodes.tolist(), n0_eff=n0.tolist()))


def run(n: int, seed0: int = 1000, workdir=None):
    cl_pksz, cl_tt, cl_sig = spectra()
    rows = []
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        tmp = Path(tmp)
        for i in range(n):
            root = tmp / f"sky{i}"
            make_ilc_dir(root, seed=seed0 + i, shape=SHAPE, res=RES, m=M, noise_uk=NOISE,
                         cl_sig=cl_sig, tau=(cl_pksz, cl_tt))
            m = run_measurement(root, root / "mask.fits", tmp / f"out{i}", CFG)["measurement"]
            rows.append((np.array(m["clkk"]), np.array(m["cov"]), np.array(m["transfer"])))
            for f in root.rglob("*.fits"):
                f.unlink()
    return rows


def summarise(rows):
    sigma_f, sig_gauss, sig_gauss0, t, info = fisher_prediction(CFG["fourier_mask"]["enabled"])
    nb = len(t)
    fits = []
    for c, cov, _ in rows:
        icov = np.linalg.inv(cov) * (CFG["sims"]["n_cov"] - nb - 2) / (CFG["sims"]["n_cov"] - 1)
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
        "info": info,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=60, help="number of simulated skies")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--out", default=None, help="JSON file for the numbers")
    p.add_argument("--n-transfer", type=int, default=16, help="transfer simulations per sky")
    p.add_argument("--n-cov", type=int, default=16, help="covariance simulations per sky")
    p.add_argument("--no-fourier-mask", action="store_true")
    a = p.parse_args(argv)
    CFG["sims"]["n_transfer"] = a.n_transfer
    CFG["sims"]["n_cov"] = a.n_cov
    CFG["fourier_mask"]["enabled"] = not a.no_fourier_mask
    t0 = time.perf_counter()
    res = summarise(run(a.n, a.seed))
    res["config"] = CFG
    res["seconds"] = time.perf_counter() - t0
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
