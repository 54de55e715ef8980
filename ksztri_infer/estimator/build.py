"""The one builder of a measurement's estimators.

See ``docs/estimator.md``, "Building a measurement's estimators".

A measurement, a foreground template, a forecast and the benchmark all need the same
object: the K estimator of legs (A, B) on a geometry, with u = sqrt(C^pkSZ), the legs'
C^tot (μK², ℓ-indexed), the CMB range [lmin, lmax], outputs up to L_max, the Fourier-mode
mask, and optionally bias-hardened against lensing and/or sources (the hardened N0 is
N^BH). :class:`EstimatorSpec` holds what does not depend on the legs; the two functions
below are the only places in the package that construct a measurement's estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

from .hardening import harden_k
from .k import KEstimator

__all__ = ["HARDENING", "EstimatorSpec", "build_k_estimator", "build_estimator_pair"]

#: the measurement's ``hardening`` choices and the contaminants each one hardens against
HARDENING = {"none": (), "lensing": ("lensing",), "sources": ("sources",), "both": ("lensing", "sources")}


@dataclass(frozen=True)
class EstimatorSpec:
    """What a measurement's estimators share.

    lmin, lmax : CMB multipoles used; Lmax : largest output multipole (the last L edge);
    hardening : a key of :data:`HARDENING`; crop : work on the smallest alias-free grid
    (the measurement keeps ``False``: its input grid is already the analysis grid).
    """

    lmin: float
    lmax: float
    Lmax: float
    hardening: str = "none"
    crop: bool = False

    def __post_init__(self):
        if self.hardening not in HARDENING:
            raise ValueError(f"hardening must be one of {list(HARDENING)}, got {self.hardening!r}")

    @property
    def against(self) -> tuple:
        """The contaminants the estimator is hardened against."""
        return HARDENING[self.hardening]


def build_k_estimator(geometry, spec: EstimatorSpec, cl_pksz, cl_tot_a, cl_tot_b=None,
                      fourier_mask=None, cl_grad=None):
    """K of legs (A, B) — plain, or hardened as ``spec.hardening`` says.

    ``cl_tot_b`` None means leg B is leg A; ``fourier_mask`` is a boolean array on the
    input half plane (modes kept) or None; ``cl_grad`` (the lensed gradient C^TT, μK²)
    is needed when hardening against lensing.
    """
    k = KEstimator(geometry, cl_pksz, cl_tot_a, spec.lmin, spec.lmax, cl_tot_b=cl_tot_b,
                   Lmax=spec.Lmax, fourier_mask=fourier_mask, crop=spec.crop)
    return harden_k(k, spec.against, cl_grad=cl_grad) if spec.against else k


def build_estimator_pair(geometry, spec: EstimatorSpec, legs, cl_tot: dict, cl_pksz,
                         fourier_mask=None, cl_grad=None):
    """The estimators (K_AB, K_CD) of legs (A, B, C, D), C^tot per leg name in ``cl_tot``;
    K_CD is K_AB itself when (C, D) = (A, B)."""
    A, B, C, D = legs

    def one(a, b):
        return build_k_estimator(geometry, spec, cl_pksz, cl_tot[a], None if a == b else cl_tot[b],
                                 fourier_mask, cl_grad)

    est_ab = one(A, B)
    return est_ab, (est_ab if (C, D) == (A, B) else one(C, D))
