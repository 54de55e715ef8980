"""The measurement's YAML schema (``ksztri measure --config``): every key has a default,
the paper's baseline (``docs/measurement.md``, "Configuration")."""

from __future__ import annotations

import numpy as np

from ..config import ConfigError, Field, validate
from ..conventions import CONVENTIONS
from ..estimator.build import HARDENING
from ..parallel import EXECUTORS

__all__ = ["MEASURE_SCHEMA", "validate_measure_config", "HARDENING", "COV_N0"]

#: the N0 that debiases each covariance simulation (``covariance.n0``)
COV_N0 = ("mcn0", "semi_analytic", "monte_carlo")



def _edges_ok(v):
    return (
        isinstance(v, list)
        and len(v) >= 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        and all(b > a for a, b in zip(v, v[1:]))
        and v[0] > 0
    )


def _count(minimum):
    return dict(check=lambda v, m=minimum: v >= m, why=f"must be ≥ {minimum}")


MEASURE_SCHEMA = {
    "legs": Field(
        list,
        default=["mv", "mv", "mv", "mv"],
        check=lambda v: len(v) == 4 and all(isinstance(x, str) and x for x in v),
        why="must list four ILC variants (legs A, B, C, D)",
    ),
    "hardening": Field(str, default="none", choices=tuple(HARDENING)),
    "cross_only": Field(bool, default=True),
    "lmin": Field(int, default=3000, **_count(2)),
    "lmax": Field(int, default=4000, **_count(3)),
    "L_edges": Field(
        list,
        default=[float(x) for x in np.linspace(5.0, 300.0, 9)],
        check=_edges_ok,
        why="must be an increasing list of positive multipoles",
    ),
    "convention": Field(str, default="unit", choices=CONVENTIONS),
    "fourier_mask": {
        "enabled": Field(bool, default=True),
        "lx": Field(float, default=90.0, **_count(0)),
        "ly": Field(float, default=50.0, **_count(0)),
    },
    "band": Field(float, default=500.0, **_count(0), doc="extra Nyquist headroom for the mask's coupling"),
    "filter": {
        "pksz": Field(
            str, default="fiducial", doc="'fiducial' (theory fiducial C^pkSZ) or 'flat' (D_l const)"
        ),
        "maps_masked": Field((bool, str), default="auto", check=lambda v: v in (True, False, "auto"),
                             why="must be true, false or auto",
                             doc="whether the ILC maps carry the mask; auto: from ILC/ilc.json's w2"),
    },
    "sims": {
        "seed": Field(int, default=0, **_count(0)),
        "n_rdn0": Field(
            int, default=64, **_count(2), doc="mean field, MCN0 and RDN0 (s = sim i, s' = sim i + 1)"
        ),
        "n_cov": Field(int, default=128, **_count(2)),
        "n_rdn0_cov": Field(
            int,
            default=8,
            **_count(1),
            doc="simulation pairs per covariance simulation for covariance.n0: monte_carlo",
        ),
        "n_transfer": Field(int, default=16, **_count(0)),
        "n_n1": Field(int, default=16, **_count(0)),
        "n_calibration": Field(int, default=2, **_count(0)),
        "kind": Field(
            str,
            default="data",
            choices=("data", "theory"),
            doc="data-tuned Gaussian sims, or 'theory' sims from the ILC file's spectra",
        ),
        "noise_files": Field(
            str,
            default=None,
            nullable=True,
            doc="path template with {sim}, {split}, {variant} of noise-only maps",
        ),
        "smooth_window": Field(int, default=101, **_count(5)),
        "noise_model": Field(
            str,
            default="isotropic",
            choices=("isotropic", "inhomogeneous"),
            doc="drawn noise stationary in the mask, or modulated by the rms map measured "
            "from the split differences",
        ),
        "noise_fwhm_arcmin": Field(
            float, default=30.0, check=lambda v: v > 0, why="must be > 0",
            doc="smoothing of the measured noise-variance map (inhomogeneous noise)",
        ),
    },
    "rdn0": {
        "use": Field(str, default="mc", choices=("mc", "semi_analytic", "mcn0")),
        "smooth_2d_pixels": Field(float, default=2.0, **_count(0)),
    },
    "transfer": {
        "enabled": Field(bool, default=True),
        "snr": Field(
            float,
            default=5.0,
            check=lambda v: v > 0,
            why="must be > 0",
            doc="injected flat C^tautau in units of the mean MCN0/w4",
        ),
        "max_tau_rms": Field(float, default=0.2, check=lambda v: 0 < v < 1, why="must be in (0, 1)"),
    },
    "covariance": {
        "signal": Field(str, default="fiducial", choices=("fiducial", "none")),
        "n0": Field(
            str,
            default="mcn0",
            choices=COV_N0,
            doc="N0 of each covariance simulation: the common MCN0, or its own RDN0 "
            "(semi-analytic, or Monte Carlo over sims.n_rdn0_cov pairs)",
        ),
    },
    "executor": {
        "kind": Field(str, default="serial", choices=EXECUTORS),
        "processes": Field(int, default=2, **_count(1)),
    },
}


def validate_measure_config(cfg: dict | None) -> dict:
    """Validated config with defaults; ConfigError naming the key on bad input."""
    out = validate(cfg, MEASURE_SCHEMA)
    if out["lmin"] >= out["lmax"]:
        raise ConfigError(f"config key lmin ({out['lmin']}) must be < lmax ({out['lmax']})")
    if out["filter"]["pksz"] not in ("fiducial", "flat"):
        raise ConfigError(
            f"config key filter.pksz must be 'fiducial' or 'flat', got {out['filter']['pksz']!r}"
        )
    nb = len(out["L_edges"]) - 1
    if out["sims"]["n_cov"] <= nb + 2:
        raise ConfigError(
            f"config key sims.n_cov: the covariance of {nb} bins needs more than {nb + 2} "
            f"simulations, got {out['sims']['n_cov']}"
        )
    if out["sims"]["noise_model"] == "inhomogeneous" and out["sims"]["noise_files"]:
        raise ConfigError(
            "config key sims.noise_model: noise files carry their own inhomogeneity; "
            "use noise_model: isotropic with sims.noise_files"
        )
    if out["covariance"]["n0"] == "monte_carlo" and out["sims"]["n_rdn0_cov"] < 2:
        raise ConfigError(
            "config key sims.n_rdn0_cov: covariance.n0 monte_carlo needs ≥ 2 simulation pairs "
            f"per covariance simulation, got {out['sims']['n_rdn0_cov']}"
        )
    if out["hardening"] != "none" and out["L_edges"][0] <= 0:
        raise ConfigError("config key L_edges must start above 0")
    return out
