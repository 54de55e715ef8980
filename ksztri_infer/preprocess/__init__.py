"""Preprocessing: harmonic ILC (minimum variance, tSZ/CIB deprojection), matched-filter source
and cluster finding, model subtraction and inpainting."""

from .clusters import cluster_model_harm, cluster_table, cluster_templates, find_clusters
from .field_eval import FieldEvaluator
from .ilc import (
    VARIANTS,
    HarmonicILC,
    ILCChannel,
    constrained_weights,
    deconvolve,
    deconvolve_spectra,
    measure_cross_spectra,
    sed_vector,
)
from .ilc_maps import ILC_SCHEMA, ILCResult, compute_ilc, load_ilc_config, run_ilc
from .inpaint import ConstrainedInpainter, hole_weight, inpaint_map, inpaint_splits
from .matched_filter import MatchedFilter, delta_harm
from .noise_power import measure_noise_power
from .peaks import find_peaks
from .source_pipeline import (
    SourceResult,
    find_sources,
    load_sources_config,
    run_sources,
    subtract_sources,
)
from .sources import Detections, FilterSettings, find_point_sources, point_source_model_harm, source_table
from .splitmaps import ArraySplitMaps, SplitMapSet, find_split_maps

__all__ = [
    "VARIANTS",
    "HarmonicILC",
    "ILCChannel",
    "constrained_weights",
    "deconvolve",
    "deconvolve_spectra",
    "measure_cross_spectra",
    "sed_vector",
    "ILC_SCHEMA",
    "run_ilc",
    "compute_ilc",
    "load_ilc_config",
    "ILCResult",
    "SplitMapSet",
    "ArraySplitMaps",
    "find_split_maps",
    "MatchedFilter",
    "measure_noise_power",
    "find_peaks",
    "delta_harm",
    "FieldEvaluator",
    "FilterSettings",
    "Detections",
    "find_point_sources",
    "point_source_model_harm",
    "source_table",
    "find_clusters",
    "cluster_model_harm",
    "cluster_table",
    "cluster_templates",
    "ConstrainedInpainter",
    "hole_weight",
    "inpaint_map",
    "inpaint_splits",
    "run_sources",
    "find_sources",
    "subtract_sources",
    "SourceResult",
    "load_sources_config",
]
