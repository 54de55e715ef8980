#!/usr/bin/env python
"""Print the log-derivatives d ln C^KK / d ln(z_mid, Δz_90) of the template models.

For the default L bins (those of the shipped grids) at (z_mid, Δz_90) points, Δz_90 =
z_05 − z_95: the old default (``spt``, Limber, i.e. the Battaglia/SPT model, velocity
dilution only), the new default (``amber``, non-Limber) and the bubble model
(``visibility``), beside the AMBER scaling the default is calibrated to. Then the
flat-sky non-Limber / Limber ratio of C_L^KK for a Gaussian kernel at z = 10.

Usage::

    python scripts/make_theory_sensitivity.py [--points 8,4 7,3] [--no-nonlimber]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    import numpy as np

    from ksztri_infer.theory.calibration import DEFAULT_SCALING, SCALING_PRESETS
    from ksztri_infer.theory.clkk import clkk
    from ksztri_infer.theory.pksz import SPTPatchyKSZ
    from ksztri_infer.theory.reionization import TanhHistory
    from ksztri_infer.theory.sensitivity import log_derivatives
    from ksztri_infer.theory.templates import KSZTemplateModel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", nargs="+", default=["8,4", "7,3", "10,2.8", "12,6"],
                    help="z_mid,dz_90 pairs (dz_90 = z_05 - z_95)")
    ap.add_argument("--no-nonlimber", action="store_true")
    args = ap.parse_args(argv)
    pre = SCALING_PRESETS[DEFAULT_SCALING]
    models = {
        "old (spt, Limber)": KSZTemplateModel({"pksz": {"model": "spt"}, "limber": True}),
        "new (amber)": KSZTemplateModel({}),
        "visibility": KSZTemplateModel({"pksz": {"model": "visibility"}}),
    }
    for pt in args.points:
        zm, dz = (float(x) for x in pt.split(","))
        res = {name: log_derivatives(m, zm, dz) for name, m in models.items()}
        L = res["new (amber)"]["L"]
        print(f"\n(z_mid, Δz_90) = ({zm:g}, {dz:g});  AMBER (SPT 2024 fit): "
              f"d/dlnΔz = {pre['alpha_dz']}, d/dln z_mid = {pre['alpha_zmid']}")
        head = " | ".join(f"{n} Δz | {n} z_mid" for n in res)
        print(f"L | {head}")
        for i, Li in enumerate(L):
            cols = " | ".join(f"{r['dlnCKK_dlndz'][i]:.3f} | {r['dlnCKK_dlnz_mid'][i]:.3f}"
                              for r in res.values())
            print(f"{Li:g} | {cols}")
        d3 = res["new (amber)"]
        print(f"D_3000 (Battaglia, all models but visibility): d/dlnΔz = "
              f"{d3['dlnD3000_dlndz']:.3f}, d/dln z_mid = {d3['dlnD3000_dlnz_mid']:.3f}")
    if not args.no_nonlimber:
        filt = models["new (amber)"].filter
        Ls = np.array([30.0, 85.0, 250.0, 500.0, 1000.0])
        print("\nnon-Limber / Limber, SPT Gaussian kernel at z_mid = 10 (default filter)")
        print("dz_10-90 | " + " | ".join(f"L={v:g}" for v in Ls))
        for d in (0.5, 1.0, 2.1, 4.0):
            m = SPTPatchyKSZ(TanhHistory(10.0, d))
            r = clkk(Ls, m, filt, limber=False) / clkk(Ls, m, filt)
            print(f"{d:g} | " + " | ".join(f"{v:.3f}" for v in r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
