"""ksztri_infer.sky: the multi-frequency sky simulator and instrument presets.

Components: lensed CMB (shipped CAMB spectra), patchy (modulated) and late-time kSZ, tSZ
clusters, radio and dusty point sources, clustered CIB, per-split instrument noise with
atmospheric 1/f and inhomogeneous depth. Maps in μK_CMB; spectra ℓ-indexed raw C_ℓ.
"""

from ..instruments import PRESETS, Channel, Instrument, get_instrument, noise_spectrum, preset_names
from ..seds import T_CMB, cib_sed_cmb, dbdt, tsz_sed, uk_per_jy_sr
from .cmb import CMBSpectra, cmb_spectra, lens_map, lensed_cmb
from .ksz import cltautau_model, late_ksz_spectrum, patchy_ksz, pksz_spectrum
from .noise import hit_map, noise_map
from .random import gaussian_harm, stream
from .simulator import (
    COMPONENTS,
    SkyFields,
    SkyRealization,
    SkySimulator,
    default_config_path,
    load_config,
    simulate,
)
from .sources import DustyPopulation, PowerLawCounts, RadioPopulation, paint_point_sources
from .tsz import ClusterPopulation, gnfw_fourier_profile, paint_y

__all__ = [
    "CMBSpectra", "cmb_spectra", "lens_map", "lensed_cmb",
    "PRESETS", "Channel", "Instrument", "get_instrument", "preset_names",
    "cltautau_model", "late_ksz_spectrum", "patchy_ksz", "pksz_spectrum",
    "hit_map", "noise_map", "noise_spectrum",
    "gaussian_harm", "stream",
    "T_CMB", "cib_sed_cmb", "dbdt", "tsz_sed", "uk_per_jy_sr",
    "SkySimulator", "SkyRealization", "SkyFields", "COMPONENTS", "default_config_path",
    "load_config", "simulate",
    "DustyPopulation", "PowerLawCounts", "RadioPopulation", "paint_point_sources",
    "ClusterPopulation", "gnfw_fourier_profile", "paint_y",
]
