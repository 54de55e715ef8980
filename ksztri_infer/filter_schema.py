"""The estimator-filter section of a config, shared by the measurement and the foreground
templates (``docs/conventions.md``, "Configuration objects").

A measurement (``ksztri measure``) and a foreground template (``ksztri templates
foreground``) must use the same filter for the template to apply to the measurement, so
both schemas take these keys from here: ``lmin``, ``lmax`` (the CMB multipoles the
estimator uses), ``L_edges`` (the output L bins, increasing, positive), ``band`` (extra
Nyquist headroom of the analysis grid for the mask's mode coupling, in multipoles),
``fourier_mask.{enabled, lx, ly}`` (the |l_x| < lx, |l_y| < ly modes removed) and
``filter.pksz`` (u² = C^pkSZ: ``fiducial`` or ``flat`` D_ℓ). Each tool adds its own keys
to the ``filter`` section (``filter_extra``). :func:`check_estimator_filter` is the
cross-key check (lmin < lmax) on the validated config object.
"""

from __future__ import annotations

import numpy as np

from .config import ConfigError, Field, at_least, increasing_edges

__all__ = ["DEFAULT_L_EDGES", "PKSZ_FILTERS", "estimator_filter_schema", "check_estimator_filter"]

#: the paper's baseline L bins: 8 bins over 5–300
DEFAULT_L_EDGES = [float(x) for x in np.linspace(5.0, 300.0, 9)]
#: the u² = C^pkSZ choices of ``filter.pksz`` (``theory.filters.filter_pksz``)
PKSZ_FILTERS = ("fiducial", "flat")


def estimator_filter_schema(filter_extra: dict | None = None) -> dict:
    """The schema keys of the estimator filter (module doc), to be unpacked into a tool's
    schema; ``filter_extra``: that tool's own keys of the ``filter`` section."""
    return {
        "lmin": at_least(2, int, default=3000),
        "lmax": at_least(3, int, default=4000),
        "L_edges": increasing_edges(list(DEFAULT_L_EDGES)),
        "band": at_least(0, float, default=500.0, doc="extra Nyquist headroom for the mask's coupling"),
        "fourier_mask": {
            "enabled": Field(bool, default=True),
            "lx": at_least(0, float, default=90.0),
            "ly": at_least(0, float, default=50.0),
        },
        "filter": {
            "pksz": Field(str, default="fiducial", choices=PKSZ_FILTERS,
                          doc="'fiducial' (theory fiducial C^pkSZ) or 'flat' (D_l const)"),
            **(filter_extra or {}),
        },
    }


def check_estimator_filter(cfg) -> None:
    """ConfigError unless ``cfg.lmin < cfg.lmax`` (``cfg``: a validated config object)."""
    if cfg.lmin >= cfg.lmax:
        raise ConfigError(f"config key lmin ({cfg.lmin}) must be < lmax ({cfg.lmax})")
