#!/usr/bin/env python
"""Validation of lensing hardening on lensing-only skies (``docs/measurement.md``).

For each sky, the same unlensed CMB and noise are written twice, lensed and unlensed
(``tests/measure_helpers.make_ilc_dir``), and ``run_measurement`` is run on both with
plain K and with lensing-hardened K. The lensing bias of C_L^KK is the lensed minus
unlensed debiased spectrum, in units of the plain measurement's error per bin; it is
averaged over skies for plain K, hardened K and hardened K with MC-N1 subtracted (from
the lensed sky only: the unlensed sky has no lensing N1, and MC-N1 does not depend on the
data, so subtracting it from both would cancel it in the difference), and
compared with the first-order ("primary") term M_Kφ² C^φφ_L of plain K, where M_Kφ is the
unit-normalised K's response to φ (the hardening's response matrix). Prints a table and
the ratios of the bin-summed biases and of the biases of a fitted fiducial-template
amplitude (weights t_L/σ_L² of a diagonal covariance); ``--json`` writes them.

Usage::

    python scripts/validate_lensing_hardening.py --skies 32 --shape 400 --out /tmp/lh

(about 20 s per sky of 400² pixels on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from measure_helpers import make_ilc_dir  # noqa: E402

from ksztri_infer.measure.pipeline import fiducial_clkk, prepare, run_measurement  # noqa: E402
from ksztri_infer.sky.cmb import cmb_spectra  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skies", type=int, default=16)
    ap.add_argument("--shape", type=int, default=400, help="grid side at 2′ pixels")
    ap.add_argument("--noise", type=float, default=5.0, help="per-split white noise, μK-arcmin")
    ap.add_argument("--edges", default="20,90,160,230,300", help="L bin edges")
    ap.add_argument("--rdn0", default="mc", choices=("mc", "semi_analytic"))
    ap.add_argument("--n-n1", type=int, default=16)
    ap.add_argument("--n-rdn0", type=int, default=8)
    ap.add_argument("--out", default="/tmp/lensing_hardening")
    ap.add_argument("--json", default=None, help="write the results here")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cs = cmb_spectra()
    n = 9001
    unl, pp, lensed = (np.array(x[:n]) for x in (cs.tt_unlensed, cs.pp, cs.tt_lensed))
    edges = [float(x) for x in a.edges.split(",")]
    cfg = {
        "lmin": 3000,
        "lmax": 4000,
        "L_edges": edges,
        "filter": {"pksz": "flat"},
        "rdn0": {"use": a.rdn0},
        "sims": {"n_rdn0": a.n_rdn0, "n_cov": 16, "n_transfer": 2, "n_n1": a.n_n1},
        "transfer": {"enabled": False},
    }
    rows = {"plain": [], "hardened": [], "hardened_n1": [], "primary": []}
    t0 = time.time()
    for seed in range(a.skies):
        got = {}
        for on in (True, False):
            root = out / f"sky{seed}_{'lensed' if on else 'unlensed'}"
            make_ilc_dir(root, seed=600 + seed, noise_uk=a.noise, cl_sig=lensed if on else unl,
                         lensing=(unl, pp), lensing_on=on, shape=(a.shape, a.shape))
            for h in ("none", "lensing"):
                c = {**cfg, "hardening": h}
                m = run_measurement(root, root / "mask.fits", out / f"m{seed}{on}{h}", c)["measurement"]
                clkk = np.array(m["clkk"])
                n1 = 0.0 if m["n1"] is None else np.array(m["n1"]) / m["w4"] / np.array(m["transfer"])
                got[(on, h)] = (clkk + n1, clkk, np.array(m["clkk_err"]))
                if on and h == "none" and seed == 0:
                    # weights of a fitted fiducial-template amplitude (diagonal covariance)
                    tmpl = np.interp(m["L_centers"], np.arange(4000), fiducial_clkk(4000))
                    w_amp = tmpl / np.array(m["clkk_err"])
                if on and h == "lensing" and seed == 0:
                    st = prepare(root, root / "mask.fits", c)
                    est = st.pair.est["ab"]
                    m01 = est.response_matrix[0, 1]
                    cpp = np.interp(est.work.lmap, np.arange(pp.size), pp)
                    primary = st.pair.binner.bin(m01**2 * cpp)
            shutil.rmtree(out / f"m{seed}{on}none", ignore_errors=True)
            shutil.rmtree(out / f"m{seed}{on}lensing", ignore_errors=True)
            shutil.rmtree(root, ignore_errors=True)
        err = got[(True, "none")][2]
        rows["plain"].append((got[(True, "none")][0] - got[(False, "none")][0]) / err)
        rows["hardened"].append((got[(True, "lensing")][0] - got[(False, "lensing")][0]) / err)
        rows["hardened_n1"].append((got[(True, "lensing")][1] - got[(False, "lensing")][0]) / err)
        rows["primary"].append(primary / err)
        print(f"sky {seed + 1}/{a.skies} done ({time.time() - t0:.0f} s)", flush=True)
    res = {"config": {**vars(a), "edges": edges}, "bins": {}, "sum": {}}
    for k, v in rows.items():
        v = np.array(v)
        sem = v.std(axis=0, ddof=1) / np.sqrt(len(v)) if len(v) > 1 else np.zeros(v.shape[1])
        tot = v.sum(axis=1)
        res["bins"][k] = {"mean": v.mean(axis=0).tolist(), "sem": sem.tolist()}
        res["sum"][k] = {"mean": float(tot.mean()),
                         "sem": float(tot.std(ddof=1) / np.sqrt(len(tot))) if len(tot) > 1 else 0.0}
    print("lensing bias / σ_L (mean over skies ± its error), per L bin", edges)
    for k, b in res["bins"].items():
        print(f"  {k:12s}", " ".join(f"{m:6.2f}±{s:4.2f}" for m, s in zip(b["mean"], b["sem"])),
              f"| Σ_L {res['sum'][k]['mean']:6.2f}±{res['sum'][k]['sem']:4.2f}")
    # the bias of a fitted fiducial-template amplitude: Σ_L (t_L/σ_L) bias_L/σ_L (per sky)
    res["amplitude_weights"] = (w_amp / w_amp.sum()).tolist()
    res["amplitude"] = {}
    for k, v in rows.items():
        d = np.array(v) @ w_amp
        res["amplitude"][k] = {"mean": float(d.mean()),
                               "sem": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0}
    p = res["sum"]["plain"]["mean"]
    pa = res["amplitude"]["plain"]["mean"]
    for k in ("hardened", "hardened_n1"):
        print(f"  plain / {k}: {p / res['sum'][k]['mean']:.1f} (Σ_L bias/σ), "
              f"{pa / res['amplitude'][k]['mean']:.1f} (fitted-amplitude bias, weights "
              f"{np.round(res['amplitude_weights'], 2).tolist()})")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
