"""Analytic amplitude fits (generalised least squares) and goodness of fit.

(docs/inference.md, "Amplitude fits".) For templates t_i on the bins, data d and the
inverse covariance C⁻¹ (Hartlap-corrected where the likelihood uses it):

* per template: Â = tᵀC⁻¹d / tᵀC⁻¹t, σ = (tᵀC⁻¹t)^−½;
* jointly: F = T C⁻¹ Tᵀ, Â = F⁻¹ T C⁻¹ d, Cov(Â) = F⁻¹.

χ² = (d − Âᵀ T)ᵀ C⁻¹ (d − Âᵀ T) with probability to exceed for n_bins − n_templates degrees
of freedom.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["gls_single", "gls_joint", "chi2_pte"]


def gls_single(t, d, cinv) -> tuple[float, float]:
    """(Â, σ) for one template t."""
    t = np.asarray(t, dtype=float)
    ct = cinv @ t
    f = float(t @ ct)
    if not f > 0:
        raise ValueError("template is zero on the measurement bins: no amplitude fit")
    return float(ct @ d) / f, f ** -0.5


def gls_joint(T, d, cinv) -> tuple[np.ndarray, np.ndarray]:
    """(Â, Cov(Â)) for the templates T (n_templates, n_bins) fitted together."""
    T = np.atleast_2d(np.asarray(T, dtype=float))
    F = T @ cinv @ T.T
    try:
        cov = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        raise ValueError("templates are degenerate on the measurement bins: no joint fit") from None
    return cov @ (T @ cinv @ d), cov


def chi2_pte(chi2: float, dof: int) -> float:
    """Probability that χ² with ``dof`` degrees of freedom exceeds the value (NaN if dof ≤ 0)."""
    if dof <= 0:
        return float("nan")
    return float(stats.chi2.sf(chi2, dof))
