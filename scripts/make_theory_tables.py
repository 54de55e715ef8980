#!/usr/bin/env python
"""Regenerate the linear-theory table shipped with ``ksztri_infer.theory`` (needs CAMB).

Writes ``ksztri_infer/theory/data/planck18_linear.npz`` (float64 arrays, no pickles):

* ``k`` [1/Mpc] (log-spaced), ``z`` (redshift grid), ``pk`` [Mpc³] shape (n_z, n_k):
  the linear matter power spectrum P_m(k, z) (CDM + baryons + massive neutrinos, CAMB
  ``get_linear_matter_power_spectrum`` with ``hubble_units=False, k_hunit=False``);
* ``ell`` and ``cl_tt_lensed`` [μK²]: the lensed CMB TT C_ℓ (raw C_ℓ, ℓ-indexed from 0);
* ``params`` (JSON string) and ``camb_version`` for provenance.

The cosmology is astropy's ``Planck18`` (Planck 2018 VI, Table 2, TT,TE,EE+lowE+lensing+BAO):
H0 = 67.66, ω_b = Ob0 h², ω_c = Oc0 h², one massive neutrino Σm_ν = 0.06 eV, T_CMB = 2.7255 K,
n_s = 0.9665, σ8 = 0.8102 (A_s fixed from σ8 by a first CAMB call), τ = 0.0561.

Usage::

    python scripts/make_theory_tables.py [--out PATH] [--lmax 10000]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "ksztri_infer" / "theory" / "data" / "planck18_linear.npz"


def planck18_params() -> dict:
    from astropy.cosmology import Planck18

    h = Planck18.h
    return dict(
        H0=float(Planck18.H0.value),
        ombh2=float(Planck18.Ob0 * h**2),
        omch2=float(Planck18.meta["Oc0"] * h**2),
        mnu=float(np.sum(Planck18.m_nu.value)),
        TCMB=float(Planck18.Tcmb0.value),
        ns=float(Planck18.meta["n"]),
        sigma8=float(Planck18.meta["sigma8"]),
        tau=float(Planck18.meta["tau"]),
    )


def compute(lmax: int = 10000, kmax: float = 60.0, nk: int = 500) -> dict:
    import camb

    p = planck18_params()
    zs = np.concatenate([np.linspace(0.0, 6.0, 25), np.linspace(6.5, 30.0, 48)])

    def run(As, want_cls):
        pars = camb.set_params(
            H0=p["H0"], ombh2=p["ombh2"], omch2=p["omch2"], mnu=p["mnu"], TCMB=p["TCMB"],
            tau=p["tau"], As=As, ns=p["ns"], lmax=lmax + 500, lens_potential_accuracy=2,
            WantTensors=False, NonLinear=camb.model.NonLinear_lens,
        )
        pars.set_matter_power(redshifts=list(zs[::-1]), kmax=kmax)
        pars.WantCls = want_cls
        return camb.get_results(pars)

    As0 = 2.1e-9
    res = run(As0, False)
    s8 = float(res.get_sigma8_0())
    As = As0 * (p["sigma8"] / s8) ** 2
    res = run(As, True)
    k, z_out, pk = res.get_linear_matter_power_spectrum(
        hubble_units=False, k_hunit=False, have_power_spectra=True
    )
    order = np.argsort(z_out)
    kk = np.geomspace(1e-5, kmax * 0.95, nk)
    pk_i = np.array([np.exp(np.interp(np.log(kk), np.log(k), np.log(pk[i]))) for i in order])
    cl = res.get_cmb_power_spectra(CMB_unit="muK", raw_cl=True, lmax=lmax)["lensed_scalar"][:, 0]
    p["As"] = As
    p["sigma8_check"] = float(res.get_sigma8_0())
    return dict(
        k=kk, z=np.asarray(z_out)[order], pk=pk_i, ell=np.arange(cl.size), cl_tt_lensed=cl,
        params=json.dumps(p, sort_keys=True), camb_version=str(camb.__version__),
        command=" ".join(sys.argv),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    ap.add_argument("--lmax", type=int, default=10000)
    args = ap.parse_args(argv)
    t0 = time.time()
    data = compute(lmax=args.lmax)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **data)
    print(f"wrote {out} in {time.time() - t0:.1f} s (CAMB {data['camb_version']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
