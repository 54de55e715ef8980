#!/usr/bin/env python
"""Write the synthetic inputs of ``likelihoods/example_power_law.yaml``.

* ``likelihoods/ksz_template.txt`` — the shipped A16-like fiducial reionization C_L^KK
  (``templates/ksz_a16like_fiducial.csv``, column ``clkk_reion``), used as the pivot
  template of the power-law scaling (an illustration: the pivot of the SPT/AMBER scaling is
  z_mid = 8, Δz = 4, not the fiducial's history);
* ``likelihoods/fg_template.txt`` — a smooth foreground-bias shape, 3 × the fiducial at
  L = 100 falling as L^-1 (synthetic);
* ``likelihoods/bandpowers.json`` — a synthetic measurement on the first 8 default L bins:
  kSZ at (z_mid, Δz) = (7.7, 3.0) plus 0.8 × the foreground shape plus Gaussian noise
  (seed 0) with a 25%-of-signal diagonal covariance correlated between neighbours, from
  n_sims = 400.

Usage::

    python scripts/make_example_likelihood.py [--outdir likelihoods]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    from ksztri_infer.flatsky.io import atomic_path
    from ksztri_infer.theory.templates import DEFAULT_L_EDGES, fiducial_template

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--outdir", default=str(ROOT / "likelihoods"))
    args = ap.parse_args(argv)
    out = Path(args.outdir)
    fid = fiducial_template()
    L = np.asarray(fid.L)
    edges = np.asarray(DEFAULT_L_EDGES[:9])
    ksz_b = fid.rebin(edges).values
    f100 = float(fid.at([100.0])[0])
    fg = 3.0 * f100 * (L / 100.0) ** -1.0
    fg_b = 3.0 * f100 * np.asarray(
        type(fid)(L, (L / 100.0) ** -1.0).rebin(edges).values)
    model = ksz_b * (7.7 / 8.0) ** 2.519 * (3.0 / 4.0) ** 1.737 + 0.8 * fg_b
    sd = 0.25 * model
    R = 0.2 ** np.abs(np.subtract.outer(np.arange(8), np.arange(8)))
    cov = R * np.outer(sd, sd)
    d = model + np.random.default_rng(0).multivariate_normal(np.zeros(8), cov)
    hdr = ("synthetic example input of likelihoods/example_power_law.yaml, written by "
           "scripts/make_example_likelihood.py\nconvention: unit\n")
    for name, vals, what in (("ksz_template.txt", fid.values, "A16-like fiducial clkk_reion (pivot)"),
                             ("fg_template.txt", fg, "synthetic foreground-bias shape ~ L^-1")):
        with atomic_path(out / name) as tmp:
            np.savetxt(tmp, np.column_stack([L, vals]), fmt="%.8e",
                       header=hdr + what + "\nL clkk", comments="# ")
    meas = {"description": "synthetic bandpowers: scripts/make_example_likelihood.py (seed 0)",
            "L_edges": edges.tolist(), "L_centers": (0.5 * (edges[1:] + edges[:-1])).tolist(),
            "clkk": d.tolist(), "clkk_err": sd.tolist(), "cov": cov.tolist(), "n_sims": 400,
            "convention": "unit"}
    with atomic_path(out / "bandpowers.json") as tmp:
        tmp.write_text(json.dumps(meas, indent=1) + "\n")
    print(f"wrote {out}/ksz_template.txt, fg_template.txt, bandpowers.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
