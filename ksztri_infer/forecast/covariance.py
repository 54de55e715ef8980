"""The optional non-Gaussian covariance of a forecast: reading and checking it.

``docs/forecast.md`` ("Gaussian covariance"). ``ksztri forecast --nongaussian-cov FILE``
adds an (n_bins × n_bins) matrix of C^KK covariance (dimensionless, unit convention; e.g.
the connected part measured from simulations) to the analytic Gaussian covariance. The
file is a ``.npy`` matrix or JSON with a ``cov`` matrix. It must be a finite, symmetric,
positive semi-definite (n_bins, n_bins) matrix: an added covariance can only add
variance, and a negative direction would make the total covariance, and the Fisher
matrix, indefinite (σ = ∞ or imaginary). The total covariance is checked again to be
positive definite when the forecast builds it (:func:`require_positive_definite_total`).
Every failure is one :class:`~ksztri_infer.readers.InputError` naming the file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..readers import InputError, load_array, require_finite

__all__ = ["read_nongaussian_cov", "check_nongaussian_cov", "require_positive_definite_total"]

#: eigenvalues above −PSD_RTOL × the largest |eigenvalue| count as zero (round-off)
PSD_RTOL = 1e-10


def read_nongaussian_cov(path, n_bins: int) -> np.ndarray:
    """The (n_bins, n_bins) matrix of a ``--nongaussian-cov`` file (module doc)."""
    p = Path(path)
    what = f"--nongaussian-cov file {p}"
    if not p.is_file():
        raise InputError(f"--nongaussian-cov: file {p} does not exist")
    if p.suffix == ".npy":
        m = load_array(p, "--nongaussian-cov file")
    else:
        try:
            d = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{what} is neither .npy nor valid JSON ({exc})") from None
        if not isinstance(d, dict) or "cov" not in d:
            raise InputError(f"{what} must be JSON with a 'cov' matrix (or a .npy file)")
        try:
            m = np.asarray(d["cov"], dtype=float)
        except (TypeError, ValueError) as exc:
            why = " ".join(str(exc).split())[:100]
            raise InputError(f"{what}: 'cov' is not a matrix of numbers ({why})") from None
    return check_nongaussian_cov(m, n_bins, what)


def check_nongaussian_cov(m, n_bins: int, what: str = "the non-Gaussian covariance") -> np.ndarray:
    """``m`` as a float matrix if it is finite, (n_bins, n_bins), symmetric and positive
    semi-definite; InputError naming ``what`` otherwise."""
    try:
        m = np.asarray(m, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} is not a matrix of numbers ({' '.join(str(exc).split())[:100]})") from None
    if m.shape != (n_bins, n_bins):
        raise InputError(f"{what} must be a ({n_bins}, {n_bins}) matrix (one row and column per L bin), "
                         f"got shape {m.shape}")
    require_finite(m, what)
    scale = float(np.max(np.abs(m))) if m.size else 0.0
    if not np.allclose(m, m.T, rtol=1e-8, atol=1e-12 * scale):
        raise InputError(f"{what} is not symmetric")
    ev = np.linalg.eigvalsh(0.5 * (m + m.T))
    if ev.size and ev[0] < -PSD_RTOL * max(float(np.max(np.abs(ev))), 1e-300):
        raise InputError(f"{what} is not positive semi-definite (smallest eigenvalue {ev[0]:.3g}, "
                         f"largest {ev[-1]:.3g}): an added covariance must not remove variance")
    return m


def require_positive_definite_total(cov: np.ndarray, what: str) -> None:
    """ValueError unless the total C^KK covariance passes a Cholesky factorisation."""
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        lo = float(np.linalg.eigvalsh(0.5 * (cov + cov.T))[0])
        raise InputError(f"{what} is not positive definite (smallest eigenvalue {lo:.3g})") from None
