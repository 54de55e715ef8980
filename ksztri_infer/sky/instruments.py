"""Compatibility alias: the presets live in the neutral module :mod:`ksztri_infer.instruments`."""

from ..instruments import (  # re-exported for older imports
    PRESETS,
    Channel,
    Instrument,
    get_instrument,
    jy_sr_arcmin_to_uk_arcmin,
    preset_names,
)

__all__ = ["Channel", "Instrument", "PRESETS", "get_instrument", "preset_names",
           "jy_sr_arcmin_to_uk_arcmin"]
