"""Print how well a full-sky CAR draw of the simulator matches its input spectra.

Usage: python scripts/check_sphere_simulator.py [res_arcmin lmax seed]
(default 30 300 11: the case of tests/test_sphere_simulate.py). Per component at f150: the
largest |z| over ℓ bins of width 20 (σ² = 2C²/N_modes, plus the Poisson trispectrum of
the drawn catalogue for tSZ, radio, dusty) and χ²/n_bins. docs/sphere.md quotes its output.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from ksztri_infer.profiles import gnfw_fourier_profile
from ksztri_infer.seds import T_CMB, tsz_sed, uk_per_jy_sr
from ksztri_infer.sky import SkySimulator

ARCMIN = np.pi / 180 / 60


def main(res=30.0, lmax=300, seed=11):
    comp = {"tsz": {"y_min_arcmin2": 3e-5},
            "radio": {"s_min_mjy": 5.0, "s_max_mjy": 100.0, "alpha_std": 0.0},
            "dusty": {"s_min_mjy": 2.0, "s_max_mjy": 20.0, "beta_std": 0.0, "td_lnstd": 0.0}}
    cfg = {"seed": seed, "geometry": {"kind": "car", "res_arcmin": res}, "lmax": lmax,
           "instrument": {"channels": ["f150"]}, "components": comp}
    t0 = time.time()
    sim = SkySimulator(cfg)
    r = sim.draw(keep_components=True, components={"noise": False})
    print(f"full sky {tuple(sim.geometry.shape)} at {res}′, lmax {lmax}: draw {time.time() - t0:.1f} s")
    ch = sim.instrument.channel("f150")
    nu = ch.freq_ghz
    exp = sim.expected_spectra(ch)
    edges = np.arange(20, lmax + 1, 20)
    ell = np.arange(lmax + 1)
    idx = np.digitize(ell, edges) - 1
    ok = (idx >= 0) & (idx < edges.size - 1)
    n = np.bincount(idx[ok], (2 * ell + 1)[ok])
    m_, l_ = np.triu_indices(lmax + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    tri = {}
    for name, pop in (("radio", sim.radio), ("dusty", sim.dusty)):
        s = pop.flux(r.catalog[name], nu) * uk_per_jy_sr(nu)
        tri[name] = np.sum(s**4) / (4 * np.pi) ** 2
    cat = r.catalog["clusters"]
    yu = (cat.y_int * ARCMIN**2 * T_CMB * 1e6 * tsz_sed(nu))[:, None] * gnfw_fourier_profile(
        centres[None, :] * cat.theta500[:, None] * ARCMIN)
    tri["tsz"] = np.sum(yu**4, axis=0) / (4 * np.pi) ** 2
    for name, alm in r.channel_components["f150"].items():
        w = np.where(m_ == 0, 1.0, 2.0) * np.abs(alm) ** 2
        cl = np.bincount(l_, w, lmax + 1) / (2 * ell + 1)
        got = np.bincount(idx[ok], ((2 * ell + 1) * cl)[ok]) / n
        want = np.bincount(idx[ok], ((2 * ell + 1) * exp[name][: lmax + 1])[ok]) / n
        z = (got - want) / np.sqrt(2 * want**2 / n + tri.get(name, 0.0))
        print(f"{name:14s} max|z| = {np.max(np.abs(z)):.2f}  chi2/nbins = {np.sum(z**2) / z.size:.2f}"
              f"  (nbins {z.size})")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(*(float(args[0]), int(args[1]), int(args[2])) if args else ())
