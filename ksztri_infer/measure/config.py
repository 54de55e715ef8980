"""The measurement's YAML schema (``ksztri measure --config``): every key has a default,
the paper's baseline (``docs/measurement.md``, "Configuration").

:func:`validate_measure_config` returns the frozen, typed ``MeasureConfig`` object
(``ksztri_infer.config.validate_config``), read by attribute (``cfg.sims.n_rdn0``);
``ksztri_infer.config.as_dict`` gives the plain mapping recorded in ``measurement.json``.
"""

from __future__ import annotations

from ..config import ConfigError, Field, at_least, positive, validate_config
from ..conventions import CONVENTIONS
from ..estimator.build import HARDENING
from ..filter_schema import check_estimator_filter, estimator_filter_schema
from ..parallel import EXECUTORS

__all__ = ["MEASURE_SCHEMA", "validate_measure_config", "HARDENING", "COV_N0"]

#: the N0 that debiases each covariance simulation (``covariance.n0``)
COV_N0 = ("mcn0", "semi_analytic", "monte_carlo")


MEASURE_SCHEMA = {
    "legs": Field(
        list,
        default=["mv", "mv", "mv", "mv"],
        check=lambda v: len(v) == 4 and all(isinstance(x, str) and x for x in v),
        why="must list four ILC variants (legs A, B, C, D)",
    ),
    "hardening": Field(str, default="none", choices=tuple(HARDENING)),
    "cross_only": Field(bool, default=True),
    **estimator_filter_schema({
        "maps_masked": Field((bool, str), default="auto", check=lambda v: v in (True, False, "auto"),
                             why="must be true, false or auto",
                             doc="whether the ILC maps carry the mask; auto: from ILC/ilc.json's w2"),
    }),
    "convention": Field(str, default="unit", choices=CONVENTIONS),
    "sims": {
        "seed": at_least(0, int, default=0),
        "n_rdn0": at_least(2, int, default=64, doc="mean field, MCN0 and RDN0 (s = sim i, s' = sim i + 1)"),
        "n_cov": at_least(2, int, default=128),
        "n_rdn0_cov": at_least(
            1, int, default=8, doc="simulation pairs per covariance simulation for covariance.n0: monte_carlo"
        ),
        "n_transfer": at_least(0, int, default=16),
        "n_n1": at_least(0, int, default=16),
        "n_calibration": at_least(0, int, default=2),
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
        "smooth_window": at_least(5, int, default=101),
        "noise_model": Field(
            str,
            default="isotropic",
            choices=("isotropic", "inhomogeneous"),
            doc="drawn noise stationary in the mask, or modulated by the rms map measured "
            "from the split differences",
        ),
        "noise_fwhm_arcmin": positive(
            float, default=30.0, doc="smoothing of the measured noise-variance map (inhomogeneous noise)"
        ),
    },
    "rdn0": {
        "use": Field(str, default="mc", choices=("mc", "semi_analytic", "mcn0")),
        "smooth_2d_pixels": at_least(0, float, default=2.0),
    },
    "transfer": {
        "enabled": Field(bool, default=True),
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
        "processes": at_least(1, int, default=2),
    },
}


def validate_measure_config(cfg):
    """The validated ``MeasureConfig`` (frozen, defaults filled in) of a raw mapping, None
    (the defaults) or a ``MeasureConfig``; ConfigError naming the key on bad input."""
    out = validate_config(cfg, MEASURE_SCHEMA, "MeasureConfig")
    check_estimator_filter(out)
    nb = len(out.L_edges) - 1
    if out.sims.n_cov <= nb + 2:
        raise ConfigError(
            f"config key sims.n_cov: the covariance of {nb} bins needs more than {nb + 2} "
            f"simulations, got {out.sims.n_cov}"
        )
    if out.sims.noise_model == "inhomogeneous" and out.sims.noise_files:
        raise ConfigError(
            "config key sims.noise_model: noise files carry their own inhomogeneity; "
            "use noise_model: isotropic with sims.noise_files"
        )
    if out.covariance.n0 == "monte_carlo" and out.sims.n_rdn0_cov < 2:
        raise ConfigError(
            "config key sims.n_rdn0_cov: covariance.n0 monte_carlo needs ≥ 2 simulation pairs "
            f"per covariance simulation, got {out.sims.n_rdn0_cov}"
        )
    return out
