#!/usr/bin/env python
"""End-to-end check: default sky → sources → ILC → 4-split K spectrum vs its signal N0.

Runs ``ksztri simulate`` (shipped default, seed 0), ``ksztri sources`` (defaults) and the
default ILC on the source-subtracted splits *without* the mask (the mean field is the
bias layer's job), then the cross-split K spectrum of the MV ILC maps (ℓ 3000–4000,
Fourier mask |lx| < 90, |ly| < 50, L ≤ 2000) and prints C^× over the analytic N0 of the
signal-only spectra (ILC C^tot minus the coadd noise): ≈ 1 within the scatter when the
chain is right (the injected patchy-kSZ C^ττ is ~1e-7 and foreground residuals small),
while the all-pairs N0 with noise is several times larger. About 6 minutes on 2 cores.

Usage::

    python scripts/check_default_chain.py [--workdir DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    from ksztri_infer.estimator import KEstimator, SplitKSet, cross_split_spectrum
    from ksztri_infer.flatsky import Binner, fourier_mask, read_map
    from ksztri_infer.preprocess.ilc_maps import run_ilc
    from ksztri_infer.preprocess.source_pipeline import run_sources
    from ksztri_infer.sky.simulator import simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", default=None, help="keep the intermediate maps here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.workdir or tmp)
        sky, sub, ilc_dir = work / "sky", work / "subtracted", work / "ilc"
        simulate(None, sky, seed=0)
        run_sources(None, sky, sub)  # no mask.fits in `sub`: the ILC uses a unit mask
        run_ilc(sub, ilc_dir, None)
        maps = [read_map(ilc_dir / "mv" / f"ilc_split{k}.fits") for k in range(4)]
        g = maps[0][0]
        spectra = np.load(ilc_dir / "ilc_spectra.npz", allow_pickle=False)
        truth = np.load(sky / "truth_spectra.npz", allow_pickle=False)
    fm = fourier_mask(g, 90, 50)
    harms = [g.map2harm(m) * fm for _, m in maps]
    est = KEstimator(g, truth["cl_pksz"], spectra["cl_tot_mv"], 3000, 4000, Lmax=2000, fourier_mask=fm)
    binner = Binner(est.work, np.linspace(50, 2000, 14))
    cross = cross_split_spectrum(SplitKSet.from_splits(est, harms), binner=binner)
    signal = spectra["cl_tot_mv"] - spectra["noise_split_mv"] / 4
    n0_signal = binner.bin(est.n0_work(cl_ac=signal, cl_bd=signal, cl_ad=signal, cl_bc=signal))
    n0_all = binner.bin(est.n0_work())
    print("L centres          ", np.round(binner.centers).astype(int))
    print("C^x / N0(signal)   ", np.round(cross / n0_signal, 2))
    print("N0(all) / N0(signal)", np.round(n0_all / n0_signal, 2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
