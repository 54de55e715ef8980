"""Quadratic estimators: K (kSZ trispectrum), lensing, sources, hardening, split combinations."""

from .base import Estimator, QuadraticEstimator
from .build import HARDENING, EstimatorSpec, build_estimator_pair, build_k_estimator
from .hardening import HardenedEstimator, harden_k
from .k import CONVENTIONS, KEstimator
from .lensing import LensingEstimator, SourceEstimator
from .splits import SplitKSet, cross_split_power, cross_split_spectrum, filter_splits

__all__ = [
    "QuadraticEstimator",
    "Estimator",
    "KEstimator",
    "CONVENTIONS",
    "LensingEstimator",
    "SourceEstimator",
    "HardenedEstimator",
    "harden_k",
    "HARDENING",
    "EstimatorSpec",
    "build_k_estimator",
    "build_estimator_pair",
    "SplitKSet",
    "filter_splits",
    "cross_split_power",
    "cross_split_spectrum",
]
