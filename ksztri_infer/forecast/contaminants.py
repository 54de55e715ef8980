"""The forecast's contaminant templates: the Poisson-source trispectrum and the primary
lensing term of C^KK.

``docs/forecast.md`` ("Signal and contaminants"). The Poisson trispectrum is the package's
one (:mod:`ksztri_infer.foregrounds.poisson`, with the populations' SED fourth moments),
here for the auto spectrum of the forecast's estimator through the ILC weights; the
lensing term is R_L² C^φφ_L with R K's response to the lensing potential. Both are binned
like N0 (:func:`~ksztri_infer.forecast.noise.bin_2d`); K is unit-normalised, so both are
dimensionless C^KK.
"""

from __future__ import annotations

import numpy as np

from ..estimator import KEstimator
from ..estimator.lensing import LensingEstimator
from ..flatsky import spectrum_to_grid
from ..seds import mbb_flux_ratio, radio_flux_ratio, uk_per_jy_sr
from .experiment import Experiment
from .noise import TotalPower, bin_2d, forecast_fourier_mask
from .sky import SkyComponents, cut_ref

__all__ = ["poisson_trispectrum_clkk", "lensing_clkk"]


def poisson_trispectrum_clkk(est, exp: Experiment, sky: SkyComponents, tp: TotalPower):
    """ΔC_L^KK of unresolved Poisson sources: Σ_pop M4_pop [N_L ∫ W_l W_{L−l} r_l r_{L−l}]².

    ``docs/forecast.md`` ("Signal and contaminants"). r_ℓ = Σ_i w_i(ℓ) dT_i/dS (mean SED, μK per
    Jy/sr) is the ILC map's response to a source of unit reference flux, M4 = ∫ S⁴ dN/dS dS
    below the flux cut (the population's counts). The integral is the K estimator's response
    to a field with coupling r_l r_{L−l}, computed exactly on the grid.
    """
    geometry = est.geometry
    edges = np.asarray(exp.L_edges, float)
    lmax = int(exp.lmax)
    freqs = np.array([c.freq_ghz for c in exp.instrument.channels], float)
    fm = forecast_fourier_mask(exp, geometry)
    total = np.zeros(len(edges) - 1)
    parts = {}
    for name, pop in sky.poisson():
        s_ref = cut_ref(pop, tp.flux_cut_jy, tp.detect_ghz)
        m4 = pop.counts.moment(4, hi=s_ref)
        r = np.einsum("il,i->l", tp.weights, _mean_sed(pop, freqs))
        r2 = np.zeros(lmax + 1)
        rr = r[: lmax + 1] ** 2
        r2[: rr.size] = rr
        r2 = np.maximum(r2, 1e-300)  # K's u² must be > 0 somewhere; zeros stay negligible
        src = KEstimator(geometry, r2, tp.cl_tot, exp.lmin, exp.lmax, Lmax=float(edges[-1]),
                         fourier_mask=fm)
        resp = _response(est, src)
        parts[name] = m4 * bin_2d(geometry, resp**2, edges)
        total += parts[name]
    return total, parts


def _mean_sed(pop, nu) -> np.ndarray:
    """Mean-SED flux ratio S_ν/S_ref times μK/(Jy/sr): the source's temperature per Jy."""
    nu = np.asarray(nu, float)
    if hasattr(pop, "alpha_mean"):
        rho = radio_flux_ratio(nu, pop.nu_ref, pop.alpha_mean)
    else:
        rho = mbb_flux_ratio(nu, pop.nu_ref, pop.beta_mean, pop.td_mean)
    return np.asarray(rho, float) * uk_per_jy_sr(nu)


def _response(est, other) -> np.ndarray:
    """Response (input grid) of a plain or hardened estimator to ``other``'s coupling kernel:
    N ∫ g f for plain K, Σ_j c_j N_j ∫ g_j f for a hardened one."""
    if isinstance(est, KEstimator):
        return est.response(other)
    work = sum(c * e.response_work(other.coupling_kernel) for c, e in est._terms())
    return est.legs.to_input(work).real


def lensing_clkk(est, exp: Experiment, sky: SkyComponents, cl_tot, fmask=None):
    """Primary lensing bias R_L² C^φφ_L in the experiment's L bins (R ≈ 0 for the
    lensing-hardened K, computed, not assumed); ``est`` the forecast's estimator, ``cl_tot``
    its filter's C^tot (μK²), ``fmask`` its Fourier-mode mask on the input grid (or None)."""
    geometry = est.geometry
    edges = np.asarray(exp.L_edges, float)
    Lmax = float(edges[-1])
    lens = LensingEstimator(geometry, sky.cl_grad, cl_tot, exp.lmin, exp.lmax, Lmax=Lmax,
                            fourier_mask=fmask)
    resp = _response(est, lens)
    pp = np.zeros(int(Lmax) + 2)
    pp[: min(pp.size, sky.cl_pp.size)] = sky.cl_pp[: pp.size]
    f2 = resp**2 * spectrum_to_grid(pp, geometry.lmap)
    return bin_2d(geometry, f2, edges)
