#!/usr/bin/env python
"""Reference normalisations from pytempura for the full-sky K / source / lensing tests.

Writes ``tests/data/pytempura_reference.npz``: the input spectra (μK², ℓ = 0 … lmax), the
ℓ range, and pytempura's normalisations for them:

* ``src_profile``: ``pytempura.get_norms(["src"], …, k_ellmax=lmax, profile=u)["src"]``,
  u = sqrt(C^pkSZ) (L = 0 … lmax; pytempura cuts C^tot to k_ellmax + 1 when a profile is
  given, so k_ellmax must be ≥ lmax);
* ``src_plain``: the same without a profile (k_ellmax = Lmax);
* ``tt_phi``: the TT lensing-potential normalisation A^φ_L (``get_norms(["TT"], …)["TT"][0]``);

and a JSON ``provenance`` (script, pytempura version, inputs, date). The conversion to
``ksztri_infer.sphere`` conventions is in ``docs/sphere.md``, "Full-sky normalisations":
src_profile/u_L² = N0_L = 2 N^K_L, src_plain = N^src_L, tt_phi = N^φ_L.

Inputs: the shipped Planck 2018 lensed and lensed-gradient TT spectra
(``ksztri_infer/sky/data/cmb_spectra_planck2018.npz``), white noise of 10 μK-arcmin with
a 1.4′ FWHM beam deconvolved, C^pkSZ flat in D_ℓ (2 μK², the bench's default shape),
C^tot = lensed TT + C^pkSZ + noise; ℓ 3000–4000, L ≤ 500. About 10 s.

Usage::

    python scripts/make_pytempura_reference.py [--out tests/data/pytempura_reference.npz]
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

import numpy as np

LMIN, LMAX, LMAX_OUT = 3000, 4000, 500
NOISE_UK_ARCMIN, BEAM_FWHM_ARCMIN, PKSZ_D = 10.0, 1.4, 2.0


def reference_inputs():
    """(cl_tot, cl_grad, cl_pksz) in μK², ℓ = 0 … LMAX (module doc)."""
    from ksztri_infer.sky.cmb import cmb_spectra

    cmb = cmb_spectra()
    ell = np.arange(LMAX + 1, dtype=float)
    lensed = np.asarray(cmb["tt_lensed"], dtype=float)[: LMAX + 1]
    grad = np.asarray(cmb["tt_grad"], dtype=float)[: LMAX + 1]
    sigma = np.radians(BEAM_FWHM_ARCMIN / 60) / np.sqrt(8 * np.log(2))
    noise = (NOISE_UK_ARCMIN * np.pi / 10800) ** 2 * np.exp(ell * (ell + 1) * sigma**2)
    l1 = np.maximum(ell, 1.0)
    pksz = 2 * np.pi * PKSZ_D / (l1 * (l1 + 1))
    return lensed + pksz + noise, grad, pksz


def main(argv=None) -> int:
    import pytempura

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "tests" / "data"
                                         / "pytempura_reference.npz"))
    args = ap.parse_args(argv)
    ctot, grad, pksz = reference_inputs()
    u = np.sqrt(pksz)
    ucl, tcl = {"TT": grad}, {"TT": ctot}
    src_profile = pytempura.get_norms(["src"], ucl, ucl, tcl, LMIN, LMAX, k_ellmax=LMAX, profile=u)["src"]
    src_plain = pytempura.get_norms(["src"], ucl, ucl, tcl, LMIN, LMAX, k_ellmax=LMAX_OUT)["src"]
    tt_phi = pytempura.get_norms(["TT"], ucl, ucl, tcl, LMIN, LMAX, k_ellmax=LMAX_OUT)["TT"][0]
    prov = {
        "script": "scripts/make_pytempura_reference.py",
        "pytempura_version": pytempura.__version__,
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "inputs": {"cmb": "ksztri_infer/sky/data/cmb_spectra_planck2018.npz (tt_lensed, tt_grad)",
                   "noise_uk_arcmin": NOISE_UK_ARCMIN, "beam_fwhm_arcmin_deconvolved": BEAM_FWHM_ARCMIN,
                   "pksz_d_ell_uk2": PKSZ_D, "cl_tot": "tt_lensed + pksz + noise",
                   "lmin": LMIN, "lmax": LMAX, "Lmax": LMAX_OUT},
        "calls": {"src_profile": "get_norms(['src'], ucl, ucl, tcl, lmin, lmax, k_ellmax=lmax, profile=u)",
                  "src_plain": "get_norms(['src'], ucl, ucl, tcl, lmin, lmax, k_ellmax=Lmax)",
                  "tt_phi": "get_norms(['TT'], ucl, ucl, tcl, lmin, lmax, k_ellmax=Lmax)['TT'][0]"},
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, cl_tot=ctot, cl_grad=grad, cl_pksz=pksz, lmin=LMIN, lmax=LMAX, Lmax=LMAX_OUT,
             src_profile=np.asarray(src_profile, dtype=float), src_plain=np.asarray(src_plain, dtype=float),
             tt_phi=np.asarray(tt_phi, dtype=float), provenance=json.dumps(prov, sort_keys=True))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
