#!/usr/bin/env python
"""Regenerate the CMB spectra shipped with ``ksztri_infer.sky`` (needs CAMB).

Writes ``ksztri_infer/sky/data/cmb_spectra_planck2018.npz`` with ℓ-indexed float32 arrays
(ℓ = 0 … lmax, raw C_ℓ, not D_ℓ):

* ``tt_unlensed``, ``tt_lensed``, ``tt_grad`` (lensed-gradient TT, Fabbian et al. 2019 /
  CAMB ``get_lensed_gradient_cls``) in μK_CMB²;
* ``pp`` = C_L^φφ (dimensionless, lensing potential, non-linear Halofit lensing);
* ``params`` (JSON string) and ``camb_version`` for provenance.

Cosmology: Planck 2018 TT,TE,EE+lowE+lensing best fit (Planck 2018 VI, Table 2, col. 5):
H0 = 67.36, ω_b = 0.02237, ω_c = 0.1200, τ = 0.0544, A_s = 2.100e-9, n_s = 0.9649,
one massive neutrino with Σm_ν = 0.06 eV.

Usage::

    python scripts/make_cmb_spectra.py [--lmax 20000] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

PLANCK2018 = dict(
    H0=67.36, ombh2=0.02237, omch2=0.1200, tau=0.0544, As=2.100e-9, ns=0.9649, mnu=0.06
)

DEFAULT_OUT = (
    Path(__file__).resolve().parents[1] / "ksztri_infer" / "sky" / "data"
    / "cmb_spectra_planck2018.npz"
)


def compute(lmax: int, lens_accuracy: int = 2) -> dict:
    import camb

    pars = camb.set_params(
        H0=PLANCK2018["H0"], ombh2=PLANCK2018["ombh2"], omch2=PLANCK2018["omch2"],
        tau=PLANCK2018["tau"], As=PLANCK2018["As"], ns=PLANCK2018["ns"],
        mnu=PLANCK2018["mnu"], lmax=lmax + 500, lens_potential_accuracy=lens_accuracy,
        NonLinear=camb.model.NonLinear_lens, WantTensors=False,
    )
    res = camb.get_results(pars)
    unl = res.get_unlensed_scalar_cls(CMB_unit="muK", raw_cl=True, lmax=lmax)[:, 0]
    len_ = res.get_lensed_scalar_cls(CMB_unit="muK", raw_cl=True, lmax=lmax)[:, 0]
    grad = res.get_lensed_gradient_cls(CMB_unit="muK", raw_cl=True, lmax=lmax)[:, 0]
    pp = res.get_lens_potential_cls(lmax=lmax, raw_cl=True)[:, 0]
    out = dict(tt_unlensed=unl, tt_lensed=len_, tt_grad=grad, pp=pp)
    for k, v in out.items():
        v = np.asarray(v, dtype=float)
        v[:2] = 0.0
        out[k] = v[: lmax + 1]
    out["camb_version"] = np.array(camb.__version__)
    out["params"] = np.array(json.dumps(PLANCK2018, sort_keys=True))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lmax", type=int, default=20000)
    p.add_argument("--lens-accuracy", type=int, default=2)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = p.parse_args(argv)
    t0 = time.time()
    spec = compute(args.lmax, args.lens_accuracy)
    arrays = {
        k: (v.astype(np.float32) if v.dtype.kind == "f" else v) for k, v in spec.items()
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".part.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(args.out)
    print(f"wrote {args.out} (lmax={args.lmax}) in {time.time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
