#!/usr/bin/env python
"""Fisher forecast vs the map-level pipeline (``docs/forecast.md``, "Validation").

Draws N Gaussian split skies carrying a patchy-kSZ modulation g·sqrt(1+τ) of known C^ττ
(``tests/forecast_helpers.measure_skies``), runs the full measurement
(``ksztri_infer.measure.pipeline.run_measurement``: mean field, RDN0, transfer, simulated
covariance) on each, fits the amplitude of the injected C^KK by GLS with the pipeline's own
covariance, and compares (``ksztri_infer.forecast.validation.summarise``)

* the scatter of the fitted amplitude with the Fisher σ(A) of the same configuration
  (the package's analytic N0 / cross-split variance and Gaussian covariance);
* per bin, the Gaussian covariance with the sky-to-sky variance of C^KK and with the mean
  of the pipeline's simulated covariances.

Run from the repository root: ``python scripts/validate_forecast.py --n 200 --out v.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from forecast_helpers import measure_skies, prediction

from ksztri_infer.forecast.validation import measurement_config, summarise
from ksztri_infer.outputs import json_text


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=60, help="number of simulated skies")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--out", default=None, help="JSON file for the numbers")
    p.add_argument("--n-transfer", type=int, default=16, help="transfer simulations per sky")
    p.add_argument("--n-cov", type=int, default=16, help="covariance simulations per sky")
    p.add_argument("--no-fourier-mask", action="store_true")
    a = p.parse_args(argv)
    cfg = measurement_config(a.n_transfer, a.n_cov, not a.no_fourier_mask)
    t0 = time.perf_counter()
    res = summarise(measure_skies(a.n, cfg, a.seed), prediction(not a.no_fourier_mask), a.n_cov)
    res["config"] = cfg
    res["seconds"] = time.perf_counter() - t0
    text = json_text(res, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
