"""The one builder of the sky's foreground models from a validated sky config.

``docs/simulator.md`` ("Components"). The simulator (:class:`~ksztri_infer.sky.draw.SkySimulator`)
and the Fisher forecast (:mod:`ksztri_infer.forecast.sky`) both build the tSZ cluster
population, the radio and dusty Poisson populations and the clustered CIB from the
``components`` section of a sky config (:func:`~ksztri_infer.sky.schema.load_config`);
:func:`build_populations` is the only place that reads those keys and calls the
populations' ``from_d3000`` constructors (fluxes in the YAML are mJy, the populations
work in Jy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..seds import cib_sed_cmb
from .ksz import d_to_cl
from .sources import DustyPopulation, RadioPopulation
from .tsz import ClusterPopulation

__all__ = ["ClusteredCIB", "SkyPopulations", "build_populations"]


def _jy(mjy):
    """mJy → Jy (None stays None)."""
    return None if mjy is None else mjy * 1e-3


@dataclass(frozen=True)
class ClusteredCIB:
    """Clustered CIB: C_ℓ = C_3000 (ℓ/3000)^index at ``nu_ref_ghz`` (μK², D_3000 = ``d3000``),
    scaled to other bands with the modified-blackbody SED (β = ``beta``, T = ``t_cib`` K)."""

    d3000: float
    nu_ref_ghz: float
    index: float
    beta: float
    t_cib: float

    def cl(self, lmax: int) -> np.ndarray:
        """ℓ-indexed C_ℓ (μK²) at ``nu_ref_ghz``, 0 at ℓ = 0."""
        ell = np.arange(int(lmax) + 1)
        cl = np.zeros(int(lmax) + 1)
        cl[1:] = (ell[1:] / 3000.0) ** self.index
        return cl * d_to_cl(np.array([3000.0]), np.array([self.d3000]))[0]

    def sed(self, nu_ghz):
        """ΔT_ν / ΔT_ref (CMB units) of the clustered CIB at ``nu_ghz``."""
        return cib_sed_cmb(nu_ghz, self.nu_ref_ghz, self.beta, self.t_cib)


@dataclass(frozen=True)
class SkyPopulations:
    """The foreground models of one sky config: tSZ clusters, radio and dusty Poisson
    sources (counts at their ν_ref, per-source SED scatter) and the clustered CIB."""

    clusters: ClusterPopulation
    radio: RadioPopulation
    dusty: DustyPopulation
    cib: ClusteredCIB

    def poisson(self) -> tuple:
        """(name, population) of the Poisson source populations, radio first."""
        return (("radio", self.radio), ("dusty", self.dusty))


def build_populations(config) -> SkyPopulations:
    """The populations of a validated sky config (the ``SkyConfig`` of ``load_config``)."""
    comp = config.components
    ts = comp.tsz
    clusters = ClusterPopulation.from_d3000(
        ts.d3000, ts.nu_ref_ghz, y_min=ts.y_min_arcmin2, y_max=ts.y_max_arcmin2,
        slope=ts.slope, y_cut=ts.y_cut_arcmin2, theta_pivot=ts.theta_pivot_arcmin,
        y_pivot=ts.y_pivot_arcmin2, theta_slope=ts.theta_slope,
        theta_scatter=ts.theta_scatter)
    r = comp.radio
    radio = RadioPopulation.from_d3000(
        r.d3000, r.nu_ref_ghz, r.slope, r.s_min_mjy * 1e-3, r.s_max_mjy * 1e-3,
        _jy(r.s_cal_mjy), s_break=_jy(r.s_break_mjy), slope_bright=r.slope_bright,
        alpha_mean=r.alpha_mean, alpha_std=r.alpha_std)
    d = comp.dusty
    dusty = DustyPopulation.from_d3000(
        d.d3000, d.nu_ref_ghz, d.slope, d.s_min_mjy * 1e-3, d.s_max_mjy * 1e-3,
        _jy(d.s_cal_mjy), beta_mean=d.beta_mean, beta_std=d.beta_std,
        td_mean=d.td_mean, td_lnstd=d.td_lnstd)
    cc = comp.cib_clustered
    cib = ClusteredCIB(cc.d3000, cc.nu_ref_ghz, cc.index, cc.beta, cc.t_cib)
    return SkyPopulations(clusters, radio, dusty, cib)
