"""Semi-analytic RDN0 from the data's smoothed 2D power (``docs/measurement.md``).

The analytic Gaussian N0 of ⟨K^{AB} K^{CD}⟩ is bilinear in the pairs (C^{AC}, C^{BD}) and
(C^{AD}, C^{BC}); the realisation-dependent combination replaces one spectrum of each
product by the data's:

    RDN0 = N0[C^d_AC, C^s_BD; C^d_AD, C^s_BC] + N0[C^s_AC, C^d_BD; C^s_AD, C^d_BC] − N0[C^s; C^s]

with C^d the data's measured 2D power (divided by w2; its ratio to the model
Gaussian-smoothed on the grid) and C^s the simulations' model. For the cross-split
estimator both are cross-split (signal) spectra; for the coadd estimator, the coadd's
power. The result is multiplied by w4 to compare with spectra of masked maps. Cost:
three N0 evaluations, no simulations.

On the sphere (``kernel_form == "casimir"``) the data power is isotropic: the m-average of
the per-mode power at each ℓ (``ell_average``), its ratio to the model smoothed in ℓ by a
Gaussian of ``sigma_pix × footprint_lmin`` multipoles (the same width in ℓ as
``sigma_pix`` grid modes of a flat patch of that extent), an ℓ-indexed spectrum
(``docs/sphere.md``, "Measurement on the sphere").
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .simsets import split_powers

__all__ = ["data_power_2d", "semi_analytic_rdn0"]


def data_power_2d(
    geom, splits: dict, a: str, b: str, w2: float, cross_only: bool, sigma_pix: float = 2.0, model=None
) -> np.ndarray:
    """Smoothed 2D (cross-split or coadd) power of variants a, b on the harmonic grid of
    ``geom`` (a harmonic backend, ``docs/harmonic_backend.md``: ``smooth_power``).

    With ``model`` (ℓ-indexed, the simulations' spectrum) the *ratio* of the power to the
    model is smoothed and multiplied back: smoothing the steep damping-tail power itself
    raises it by the kernel's curvature (a few per cent of N0), while the ratio is flat.
    """
    cross, coadd, _ = split_powers(geom, splits[a], splits[b], w2)
    p = cross if cross_only else coadd
    if geom.kernel_form == "casimir":
        return _isotropic_power(geom, p, sigma_pix, model)
    # the backend's smoothing over sigma_pix grid modes (flat: a 2D Gaussian, periodic in l_y)
    if model is None:
        return geom.smooth_power(p, sigma_pix)
    grid = geom.spectrum_on_grid(np.asarray(model, float))
    ok = grid > 0
    ratio = np.ones_like(p)
    ratio[ok] = p[ok] / grid[ok]
    return grid * geom.smooth_power(ratio, sigma_pix)


def _isotropic_power(geom, p: np.ndarray, sigma_pix: float, model=None) -> np.ndarray:
    """The sphere's smoothed data power (module doc), ℓ-indexed up to ``geom.lmax``."""
    if p.shape != tuple(geom.hshape):  # the analysis alms reach further than the working grid's
        geom = geom.resampled(round((np.sqrt(1.0 + 8.0 * p.size) - 3.0) / 2.0))
    sigma = float(sigma_pix) * geom.footprint_lmin
    pl = geom.ell_average(p)
    if sigma <= 0:
        return pl
    if model is None:
        return gaussian_filter1d(pl, sigma, mode="nearest")
    m = np.zeros(pl.size)
    model = np.asarray(model, float)[: pl.size]
    m[: model.size] = model
    ok = m > 0
    ratio = np.ones_like(pl)
    ratio[ok] = pl[ok] / m[ok]
    return m * gaussian_filter1d(ratio, sigma, mode="nearest")


def semi_analytic_rdn0(
    pair, data_splits: dict, model: dict, w2: float, w4: float, cross_only: bool, sigma_pix: float = 2.0
) -> np.ndarray:
    """Binned semi-analytic RDN0 (module doc). ``model[(a, b)]``: ℓ-indexed sim spectra."""
    A, B, C, D = pair.legs
    geom = pair.work

    def s(a, b):
        return model[(a, b)] if (a, b) in model else model[(b, a)]

    def d(a, b):
        return data_power_2d(geom, data_splits, a, b, w2, cross_only, sigma_pix, model=s(a, b))

    ab, cd = pair.est["ab"], pair.est["cd"]
    n_ds = ab.n0_work(cd, cl_ac=d(A, C), cl_bd=s(B, D), cl_ad=d(A, D), cl_bc=s(B, C))
    n_sd = ab.n0_work(cd, cl_ac=s(A, C), cl_bd=d(B, D), cl_ad=s(A, D), cl_bc=d(B, C))
    n_ss = ab.n0_work(cd, cl_ac=s(A, C), cl_bd=s(B, D), cl_ad=s(A, D), cl_bc=s(B, C))
    return w4 * pair.binner.bin(n_ds + n_sd - n_ss)
