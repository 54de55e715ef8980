"""Compatibility alias: the SEDs live in the neutral module :mod:`ksztri_infer.seds`."""

from ..seds import (  # re-exported for older imports
    T_CMB,
    cib_sed_cmb,
    dbdt,
    mbb_flux_ratio,
    planck_bnu,
    radio_flux_ratio,
    tsz_sed,
    uk_per_jy_sr,
)

__all__ = ["T_CMB", "planck_bnu", "dbdt", "uk_per_jy_sr", "tsz_sed", "radio_flux_ratio",
           "mbb_flux_ratio", "cib_sed_cmb"]
