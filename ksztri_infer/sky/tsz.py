"""Thermal SZ clusters: Poisson halos with a GNFW (Arnaud et al. 2010) pressure profile.

Model
-----
* Clusters are Poisson distributed on the patch with n̄ per sr.
* Integrated Compton Y (within the truncation sphere 5 R500, in arcmin²) follows
  dN/dY ∝ Y^−slope exp(−Y/Y_cut) on [Y_min, Y_max] — a power law cut off where the
  halo mass function falls exponentially.
* Angular size θ500 = θ_piv (Y/Y_piv)^a · e^{σ ε}, ε ~ N(0, 1): at fixed redshift
  Y ∝ M^{5/3} and θ500 ∝ M^{1/3} (so a ≈ 0.2); the redshift spread is the log-normal
  scatter σ.
* Profile: the Arnaud et al. (2010, A&A 517, A92) universal pressure profile
  P(x) ∝ (c x)^−γ [1 + (c x)^α]^{−(β−γ)/α}, x = r/R500, c = 1.177, γ = 0.3081, α = 1.0510,
  β = 5.4905, truncated at x = 5. The projected y profile's 2D transform equals the 3D
  transform of P (line of sight through the whole truncated sphere):
  u(q) = ∫₀⁵ P(x) x² sinc(q x) dx / ∫₀⁵ P(x) x² dx, q = ℓ θ500, so y(l) = Y u(ℓ θ500).
* SED: ΔT = T_CMB f(ν) y with f(x) = x coth(x/2) − 4 (non-relativistic).

Painting: clusters are binned in ln θ500; per bin the Y-weighted deltas and the
Y·(ln θ − ln θ_bin) weighted deltas are transformed and multiplied by u and by its
log-derivative (first-order Taylor expansion in ln θ: profile error ≲ w²/8 for bin
width w).

Calibration: n̄ is fixed so that D_3000 = ``d3000`` μK² at ``nu_ref`` (default
3.42 μK² at 143 GHz, Reichardt et al. 2021, ApJ 908, 199).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..flatsky import ARCMIN, FlatSkyGeometry
from ..profiles import gnfw_fourier_profile
from ..seds import T_CMB, tsz_sed
from .sources import MAX_SOURCES, uniform_positions

__all__ = ["gnfw_fourier_profile", "ClusterPopulation", "ClusterCatalog", "paint_y"]

ARCMIN2 = ARCMIN**2
@dataclass
class ClusterCatalog:
    """Drawn clusters: positions (arcmin), flat pixel index, Y (arcmin²), θ500 (arcmin)."""

    y_arcmin: np.ndarray
    x_arcmin: np.ndarray
    pix: np.ndarray
    y_int: np.ndarray
    theta500: np.ndarray

    def __len__(self):
        return self.y_int.size


class ClusterPopulation:
    """Poisson clusters with the Y and θ500 distributions of the module docstring.

    Y values in arcmin², angles in arcmin. ``n_per_sr`` is the mean number per sr.
    """

    def __init__(self, n_per_sr: float, y_min: float = 1e-6, y_max: float = 0.05,
                 slope: float = 2.0, y_cut: float = 2e-3, theta_pivot: float = 2.0,
                 y_pivot: float = 1e-4, theta_slope: float = 0.2, theta_scatter: float = 0.3):
        if not (0 < y_min < y_max):
            raise ValueError(f"need 0 < y_min < y_max, got {y_min}, {y_max}")
        if y_cut <= 0 or theta_pivot <= 0 or y_pivot <= 0 or theta_scatter < 0 or n_per_sr < 0:
            raise ValueError("y_cut, theta_pivot, y_pivot must be > 0; theta_scatter, n ≥ 0")
        self.n_per_sr = float(n_per_sr)
        self.y_min, self.y_max, self.slope, self.y_cut = y_min, y_max, slope, y_cut
        self.theta_pivot, self.y_pivot = theta_pivot, y_pivot
        self.theta_slope, self.theta_scatter = theta_slope, theta_scatter
        lny = np.linspace(np.log(y_min), np.log(y_max), 4001)
        yy = np.exp(lny)
        dens = yy ** (1 - slope) * np.exp(-yy / y_cut)  # dN/dlnY up to a constant
        cdf = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(lny))])
        self._lny, self._pdf_lny = lny, dens / cdf[-1]
        self._cdf = cdf / cdf[-1]

    # ---------------------------------------------------------------- statistics
    def theta_median(self, y_int) -> np.ndarray:
        return self.theta_pivot * (np.asarray(y_int) / self.y_pivot) ** self.theta_slope

    def cdf_y(self, y_int) -> np.ndarray:
        return np.interp(np.log(y_int), self._lny, self._cdf)

    def mean_u2(self, ell, nodes: int = 40, y_stride: int = 8) -> np.ndarray:
        """E[Y² u(ℓθ500)²] in sr² per cluster, as a function of ℓ (array).

        Quadrature: trapezoid in ln Y on every ``y_stride``-th point of the Y table,
        Gauss–Hermite (``nodes``) over the log-normal θ500 scatter.
        """
        ell = np.atleast_1d(np.asarray(ell, dtype=float))
        z, w = np.polynomial.hermite_e.hermegauss(nodes)
        w = w / w.sum()
        lny = self._lny[::y_stride]
        pdf = self._pdf_lny[::y_stride]
        yy = np.exp(lny)
        th = self.theta_median(yy)[:, None] * np.exp(self.theta_scatter * z)[None, :] * ARCMIN
        f_y = pdf * (yy * ARCMIN2) ** 2
        tw = np.zeros(lny.size)
        dl = np.diff(lny)
        tw[:-1] += 0.5 * dl
        tw[1:] += 0.5 * dl
        out = np.empty(ell.size)
        for i0 in range(0, ell.size, 64):
            le = ell[i0:i0 + 64]
            u2 = gnfw_fourier_profile(le[:, None, None] * th[None]) ** 2 @ w
            out[i0:i0 + 64] = u2 @ (f_y * tw)
        return out

    def cl_y(self, ell) -> np.ndarray:
        """Expected Poisson C_ℓ^yy (dimensionless y², per sr) at multipoles ``ell``."""
        return self.n_per_sr * self.mean_u2(ell)

    def cl_y_ell(self, lmax: int, nodes: int = 400) -> np.ndarray:
        """C_ℓ^yy at every ℓ ≤ ``lmax`` (ℓ-indexed, 0 at ℓ = 0), linearly interpolated from
        :meth:`cl_y` at ``nodes`` log-spaced multipoles in [1, lmax] (and lmax itself)."""
        lmax = int(lmax)
        l_s = np.unique(np.concatenate([np.geomspace(1, lmax, nodes), [lmax]]))
        cl = np.interp(np.arange(lmax + 1), l_s, self.cl_y(l_s))
        cl[0] = 0.0
        return cl

    def cl_uk(self, ell, nu_a: float, nu_b: float | None = None) -> np.ndarray:
        """Expected tSZ cross power in μK_CMB² between ``nu_a`` and ``nu_b``."""
        nu_b = nu_a if nu_b is None else nu_b
        fac = (T_CMB * 1e6) ** 2 * tsz_sed(nu_a) * tsz_sed(nu_b)
        return fac * self.cl_y(ell)

    @classmethod
    def from_d3000(cls, d3000: float, nu_ref: float = 143.0, **kw) -> ClusterPopulation:
        """Population whose D_3000 at ``nu_ref`` is ``d3000`` μK²."""
        if not np.isfinite(d3000) or d3000 < 0:
            raise ValueError(f"d3000 must be ≥ 0, got {d3000}")
        unit = cls(1.0, **kw)
        target = d3000 * 2 * np.pi / (3000 * 3001) / (T_CMB * 1e6 * tsz_sed(nu_ref)) ** 2
        return cls(target / unit.mean_u2(3000.0)[0], **kw)

    # ------------------------------------------------------------------ drawing
    def draw(self, geometry: FlatSkyGeometry, rng: np.random.Generator) -> ClusterCatalog:
        lam = self.n_per_sr * geometry.area
        if lam > MAX_SOURCES:
            raise ValueError(f"{lam:.3g} clusters expected on the patch; raise y_min")
        n = int(rng.poisson(lam))
        y, x, pix = uniform_positions(geometry, n, rng)
        return ClusterCatalog(y, x, pix, *self.draw_properties(n, rng))

    def draw_properties(self, n: int, rng: np.random.Generator):
        """(Y in arcmin², θ500 in arcmin) of ``n`` clusters: Y from its distribution, then θ500
        with its log-normal scatter (the draws after the positions, on any geometry)."""
        y_int = np.exp(np.interp(rng.uniform(size=n), self._cdf, self._lny))
        theta = self.theta_median(y_int) * np.exp(self.theta_scatter * rng.standard_normal(n))
        return y_int, theta


def paint_y(geometry: FlatSkyGeometry, cat: ClusterCatalog, bin_width: float = 0.2):
    """Harmonic Compton-y field (sr) of a cluster catalogue (unbeamed)."""
    if bin_width <= 0 or bin_width > 1:
        raise ValueError(f"bin_width must be in (0, 1], got {bin_width}")
    out = np.zeros(geometry.hshape, dtype=complex)
    if len(cat) == 0:
        return out
    npix = geometry.shape[0] * geometry.shape[1]
    lnth = np.log(cat.theta500 * ARCMIN)
    ib = np.floor(lnth / bin_width).astype(np.int64)
    weight = cat.y_int * ARCMIN2 / geometry.pixel_area  # Y/Δ² per delta
    for b in np.unique(ib):
        sel = ib == b
        c = (b + 0.5) * bin_width
        q = geometry.lmap * np.exp(c)
        m0 = np.bincount(cat.pix[sel], weights=weight[sel], minlength=npix)
        out += geometry.map2harm(m0.reshape(geometry.shape)) * gnfw_fourier_profile(q)
        m1 = np.bincount(cat.pix[sel], weights=weight[sel] * (lnth[sel] - c), minlength=npix)
        out += geometry.map2harm(m1.reshape(geometry.shape)) * gnfw_fourier_profile(
            q, derivative=True)
    return out
