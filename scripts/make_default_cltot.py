#!/usr/bin/env python
"""Regenerate ``templates/cltot_default_sky_ilc.npz``: C^tot of the default sky's ILC maps.

Simulates the built-in default sky (``ksztri simulate``, seed 0: 20°×20° at 0.5′, ACT
f090/f150 in 4 splits + Planck 217/353/545), finds and subtracts S/N > 4 point sources
and S/N > 5 clusters (``ksztri sources``, defaults) as the data analysis would, runs the
default harmonic ILC on the result (``ksztri ilc``), and keeps each variant's
beam-deconvolved, smoothed total spectrum of the coadded ILC map (``cl_tot_<variant>``,
μK², ℓ-indexed; ``cl_tot`` is the MV one).
This is the C^tot of the ACT-DR6-like K filter the shipped templates use
(``filter.cltot: default_sky_ilc``).

Usage::

    python scripts/make_default_cltot.py [--out templates/cltot_default_sky_ilc.npz] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    from ksztri_infer.flatsky.io import atomic_path
    from ksztri_infer.preprocess.ilc_maps import run_ilc
    from ksztri_infer.preprocess.source_pipeline import run_sources
    from ksztri_infer.sky.simulator import simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "templates" / "cltot_default_sky_ilc.npz"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        sky, sub = Path(tmp) / "sky", Path(tmp) / "subtracted"
        simulate(None, sky, seed=args.seed)
        run_sources(None, sky, sub)
        shutil.copyfile(sky / "mask.fits", sub / "mask.fits")
        res = run_ilc(sub, Path(tmp) / "ilc", None)
    sp = res["spectra"]
    variants = res["summary"]["variants"]
    provenance = {
        "command": "python scripts/make_default_cltot.py " + " ".join(sys.argv[1:]),
        "what": "C^tot (uK^2, l-indexed) of the coadded ILC map of the default simulated sky",
        "sky": "ksztri simulate (shipped default config) -> ksztri sources (defaults)",
        "seed": args.seed,
        "ilc_config": res["summary"]["config"], "channels": res["summary"]["channels"],
    }
    with atomic_path(args.out) as tmp_file:
        with open(tmp_file, "wb") as fh:
            np.savez(fh, ell=sp["ell"], cl_tot=sp["cl_tot_mv"],
                     **{f"cl_tot_{v}": sp[f"cl_tot_{v}"] for v in variants},
                     provenance=json.dumps(provenance, default=float))
    print(f"wrote {args.out} in {time.time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
