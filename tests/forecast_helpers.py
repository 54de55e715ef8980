"""Map-level skies for the forecast's validation (``docs/forecast.md``, "Validation"): each
sky drawn with :func:`measure_helpers.make_ilc_dir` and measured with the full pipeline.
Used by ``tests/test_forecast_validation.py`` and ``scripts/validate_forecast.py``; the
configuration, the Fisher prediction and the comparison are
:mod:`ksztri_infer.forecast.validation`."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from measure_helpers import make_ilc_dir, noise_cl, signal_cl

from ksztri_infer.forecast import validation as v
from ksztri_infer.measure.pipeline import run_measurement


def prediction(fmask_on: bool = True) -> v.Prediction:
    """The Fisher prediction for the validation skies drawn by :func:`measure_skies`."""
    return v.fisher_prediction(signal_cl(), noise_cl(v.NOISE), fmask_on)


def measure_skies(n: int, cfg: dict, seed0: int = 1000, workdir=None) -> list:
    """(C^KK_b, covariance, transfer) of ``n`` skies (seeds seed0, seed0 + 1, …) measured
    with ``cfg`` (:func:`ksztri_infer.forecast.validation.measurement_config`)."""
    cl_pksz, cl_tt, cl_sig = v.validation_spectra(signal_cl())
    rows = []
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        tmp = Path(tmp)
        for i in range(n):
            root = tmp / f"sky{i}"
            make_ilc_dir(root, seed=seed0 + i, shape=v.SHAPE, res=v.RES, m=v.M, noise_uk=v.NOISE,
                         cl_sig=cl_sig, tau=(cl_pksz, cl_tt))
            m = run_measurement(root, root / "mask.fits", tmp / f"out{i}", cfg)["measurement"]
            rows.append((np.array(m["clkk"]), np.array(m["cov"]), np.array(m["transfer"])))
            for f in root.rglob("*.fits"):
                f.unlink()
    return rows
