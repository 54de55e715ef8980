"""Poisson point sources: radio galaxies and dusty star-forming galaxies (the Poisson CIB).

Model
-----
Sources are Poisson distributed on the patch (uniform positions), with differential
counts dN/dS = n₀ S^−γ per sr per Jy at the reference frequency ν_ref, for
s_min ≤ S ≤ s_max (Jy), optionally steepening to S^−γ_bright above s_break (radio: the
Euclidean 2.5 at the bright end). Each source has its own SED:

* radio: S_ν = S_ref (ν/ν_ref)^α with α ~ N(α_mean, α_std) per source
  (flat-spectrum synchrotron sources dominate at 90–150 GHz; α ≈ −0.5 ± 0.3,
  e.g. Mocanu et al. 2013, Datta et al. 2019);
* dusty: a modified blackbody S_ν ∝ ν^β B_ν(T_d) with β ~ N(β_mean, β_std) and
  ln T_d ~ N(ln T_mean, σ_lnT) per source (observed-frame T_d; β ≈ 1.2–1.7,
  T_d ≈ 24 K, cf. SO forecasts Ade et al. 2019, Planck 2013 XXX).

A source of flux S (Jy) occupying one pixel of solid angle Δ² is a temperature
S/Δ² · (dB/dT)⁻¹ in that pixel; painting deltas on the grid and convolving with the beam
in harmonic space has no pixel window (the delta's transform is exactly S e^{−il·x}).

The Poisson power is white: C_ℓ^{ab} = (dB/dT)_a⁻¹ (dB/dT)_b⁻¹ ∫ dS dN/dS S_a S_b,
computed here analytically (power law) times the SED-scatter average (closed form for the
radio log-normal ratio, Gauss–Hermite quadrature for the dusty SED).

Calibration (``from_d3000``): n₀ is fixed so that sources with S < s_cal give
D_3000 = ``d3000`` μK² at ν_ref. Published levels (D_3000 at 148–150 GHz):
radio ≈ 3.1 μK² below ≈ 15 mJy (ACT, Dunkley et al. 2013, JCAP 07, 025, a_s);
Poisson CIB ≈ 7 μK² (Dunkley et al. 2013 a_p = 6.9 ± 0.5; Reichardt et al. 2021,
ApJ 908, 199: 7.24 ± 0.63 at 150 GHz).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..flatsky import FlatSkyGeometry
from ..seds import mbb_flux_ratio, radio_flux_ratio, uk_per_jy_sr

__all__ = [
    "PowerLawCounts",
    "SourceCatalog",
    "RadioPopulation",
    "DustyPopulation",
    "paint_point_sources",
    "uniform_positions",
    "MAX_SOURCES",
]

MAX_SOURCES = 30_000_000  # a guard against configs that would exhaust memory


def _int_power(k: float, lo: float, hi: float) -> float:
    """∫_lo^hi S^k dS."""
    if hi <= lo:
        return 0.0
    if abs(k + 1) < 1e-12:
        return float(np.log(hi / lo))
    return float((hi ** (k + 1) - lo ** (k + 1)) / (k + 1))


@dataclass(frozen=True)
class PowerLawCounts:
    """dN/dS = ``n0`` S^−``slope`` (sr⁻¹ Jy⁻¹) for ``s_min`` ≤ S ≤ ``s_max`` (Jy).

    With ``s_break``, the counts steepen (continuously) to S^−``slope_bright`` above it —
    e.g. radio counts approach the Euclidean slope 2.5 above ~100 mJy at 150 GHz.
    """

    n0: float
    slope: float
    s_min: float
    s_max: float
    s_break: float | None = None
    slope_bright: float = 2.5

    def __post_init__(self):
        if not (0 < self.s_min < self.s_max) or not np.isfinite(self.s_max):
            raise ValueError(f"need 0 < s_min < s_max, got s_min={self.s_min}, s_max={self.s_max}")
        if not np.isfinite(self.n0) or self.n0 < 0:
            raise ValueError(f"n0 must be ≥ 0, got {self.n0}")
        if self.s_break is not None and not (self.s_min < self.s_break):
            raise ValueError(f"s_break must exceed s_min, got {self.s_break}")

    @property
    def _segments(self):
        """[(lo, hi, amplitude, slope)] with dN/dS = amplitude · S^−slope on [lo, hi]."""
        if self.s_break is None or self.s_break >= self.s_max:
            return [(self.s_min, self.s_max, self.n0, self.slope)]
        b = self.s_break
        amp2 = self.n0 * b ** (self.slope_bright - self.slope)
        return [(self.s_min, b, self.n0, self.slope), (b, self.s_max, amp2, self.slope_bright)]

    @classmethod
    def from_power(cls, cl_jy2_sr: float, slope: float, s_min: float, s_max: float,
                   s_cal: float | None = None, s_break: float | None = None,
                   slope_bright: float = 2.5) -> PowerLawCounts:
        """Counts whose sources below ``s_cal`` give Poisson power ``cl_jy2_sr`` (Jy²/sr)."""
        s_cal = s_max if s_cal is None else min(s_cal, s_max)
        if s_cal <= s_min:
            raise ValueError(f"s_cal ({s_cal}) must exceed s_min ({s_min})")
        unit = cls(1.0, slope, s_min, s_max, s_break, slope_bright)
        return cls(cl_jy2_sr / unit.moment(2, hi=s_cal), slope, s_min, s_max, s_break,
                   slope_bright)

    def dnds(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        out = np.zeros_like(s)
        for lo, hi, amp, sl in self._segments:
            sel = (s >= lo) & (s <= hi)
            out[sel] = amp * s[sel] ** (-sl)
        return out

    def moment(self, k: float, lo: float | None = None, hi: float | None = None) -> float:
        """∫ S^k dN/dS dS over [lo, hi] ∩ [s_min, s_max] (per sr)."""
        lo = self.s_min if lo is None else max(lo, self.s_min)
        hi = self.s_max if hi is None else min(hi, self.s_max)
        return float(sum(amp * _int_power(k - sl, max(lo, a), min(hi, b))
                         for a, b, amp, sl in self._segments))

    @property
    def n_per_sr(self) -> float:
        return self.moment(0)

    def cdf(self, s) -> np.ndarray:
        """Fraction of sources with flux below ``s``."""
        s = np.clip(np.asarray(s, dtype=float), self.s_min, self.s_max)
        out = np.zeros_like(s)
        for a, b, amp, sl in self._segments:
            out += amp * _int_power_vec(-sl, a, np.clip(s, a, b))
        return out / self.n_per_sr

    def ppf(self, u) -> np.ndarray:
        """Inverse of :meth:`cdf` (for inverse-transform sampling)."""
        u = np.asarray(u, dtype=float) * self.n_per_sr
        out = np.empty_like(u)
        base = 0.0
        segs = self._segments
        for i, (a, b, amp, sl) in enumerate(segs):
            n_seg = amp * _int_power(-sl, a, b)
            sel = (u >= base) if i == len(segs) - 1 else (u >= base) & (u < base + n_seg)
            x = (u[sel] - base) / amp  # ∫_a^s S^−sl dS = x
            k = 1 - sl
            if abs(k) < 1e-12:
                out[sel] = a * np.exp(x)
            else:
                out[sel] = (a**k + k * x) ** (1 / k)
            base += n_seg
        return np.clip(out, self.s_min, self.s_max)


def _int_power_vec(k: float, lo: float, hi: np.ndarray) -> np.ndarray:
    """∫_lo^hi S^k dS for an array of upper limits."""
    if abs(k + 1) < 1e-12:
        return np.log(hi / lo)
    return (hi ** (k + 1) - lo ** (k + 1)) / (k + 1)


def uniform_positions(geometry: FlatSkyGeometry, n: int, rng: np.random.Generator):
    """``n`` uniform positions: (y, x) in arcmin from the map corner and flat pixel indices."""
    ny, nx = geometry.shape
    ry, rx = np.broadcast_to(np.asarray(geometry.res_arcmin, float), (2,))
    y = rng.uniform(0, ny * ry, n)
    x = rng.uniform(0, nx * rx, n)
    iy = np.minimum((y / ry).astype(np.int64), ny - 1)
    ix = np.minimum((x / rx).astype(np.int64), nx - 1)
    return y, x, iy * nx + ix


@dataclass
class SourceCatalog:
    """Drawn sources: positions (arcmin), flat pixel index, reference flux (Jy), SED params."""

    y_arcmin: np.ndarray
    x_arcmin: np.ndarray
    pix: np.ndarray
    s_ref: np.ndarray
    params: dict

    def __len__(self):
        return self.s_ref.size


def paint_point_sources(geometry: FlatSkyGeometry, pix: np.ndarray, flux_jy: np.ndarray,
                        nu_ghz: float) -> np.ndarray:
    """Harmonic temperature (μK_CMB · sr) of point sources of flux ``flux_jy`` at ``nu_ghz``.

    ``pix`` are flat pixel indices (row-major). Unbeamed: multiply by B_ℓ afterwards.
    """
    npix = geometry.shape[0] * geometry.shape[1]
    m = np.bincount(pix, weights=flux_jy, minlength=npix).reshape(geometry.shape)
    m *= uk_per_jy_sr(nu_ghz) / geometry.pixel_area
    return geometry.map2harm(m)


class _Population:
    counts: PowerLawCounts
    nu_ref: float

    def mean_number(self, area_sr: float) -> float:
        return self.counts.n_per_sr * area_sr

    def draw(self, geometry: FlatSkyGeometry, rng: np.random.Generator) -> SourceCatalog:
        lam = self.mean_number(geometry.area)
        if lam > MAX_SOURCES:
            raise ValueError(
                f"{type(self).__name__}: {lam:.3g} sources expected on the patch, more than "
                f"{MAX_SOURCES}; raise s_min"
            )
        n = int(rng.poisson(lam))
        y, x, pix = uniform_positions(geometry, n, rng)
        return SourceCatalog(y, x, pix, *self.draw_fluxes(n, rng))

    def draw_fluxes(self, n: int, rng: np.random.Generator):
        """(reference fluxes in Jy, SED parameters) of ``n`` sources (the draws after the
        positions, on any geometry)."""
        s = self.counts.ppf(rng.uniform(size=n))
        return s, self._draw_params(n, rng)

    def power_jy(self, nu_a: float, nu_b: float | None = None, s_cut: float | None = None):
        """Expected Poisson cross power (Jy²/sr) of sources with S_ref < ``s_cut``."""
        nu_b = nu_a if nu_b is None else nu_b
        return self.counts.moment(2, hi=s_cut) * self._sed_moment(nu_a, nu_b)

    def cl_uk(self, nu_a: float, nu_b: float | None = None, s_cut: float | None = None):
        """Expected Poisson cross power in μK_CMB² (white, ℓ-independent)."""
        nu_b = nu_a if nu_b is None else nu_b
        return self.power_jy(nu_a, nu_b, s_cut) * uk_per_jy_sr(nu_a) * uk_per_jy_sr(nu_b)


class RadioPopulation(_Population):
    """Radio sources: power-law counts at ``nu_ref`` and per-source spectral index."""

    def __init__(self, counts: PowerLawCounts, nu_ref: float, alpha_mean: float = -0.5,
                 alpha_std: float = 0.3):
        if alpha_std < 0:
            raise ValueError(f"alpha_std must be ≥ 0, got {alpha_std}")
        self.counts, self.nu_ref = counts, float(nu_ref)
        self.alpha_mean, self.alpha_std = float(alpha_mean), float(alpha_std)

    @classmethod
    def from_d3000(cls, d3000: float, nu_ref: float, slope: float, s_min: float, s_max: float,
                   s_cal: float | None = None, s_break: float | None = None,
                   slope_bright: float = 2.5, **kw) -> RadioPopulation:
        cl = d3000 * 2 * np.pi / (3000 * 3001) / uk_per_jy_sr(nu_ref) ** 2
        counts = PowerLawCounts.from_power(cl, slope, s_min, s_max, s_cal, s_break, slope_bright)
        return cls(counts, nu_ref, **kw)

    def _draw_params(self, n, rng):
        return {"alpha": rng.normal(self.alpha_mean, self.alpha_std, n)}

    def flux(self, cat: SourceCatalog, nu_ghz: float) -> np.ndarray:
        return cat.s_ref * radio_flux_ratio(nu_ghz, self.nu_ref, cat.params["alpha"])

    def _sed_moment(self, nu_a, nu_b) -> float:
        """E[(ν_a/ν_ref)^α (ν_b/ν_ref)^α] for Gaussian α (log-normal moment)."""
        lr = np.log(nu_a / self.nu_ref) + np.log(nu_b / self.nu_ref)
        return float(np.exp(self.alpha_mean * lr + 0.5 * (self.alpha_std * lr) ** 2))


class DustyPopulation(_Population):
    """Dusty galaxies: power-law counts at ``nu_ref``, per-source modified blackbody."""

    def __init__(self, counts: PowerLawCounts, nu_ref: float, beta_mean: float = 1.5,
                 beta_std: float = 0.2, td_mean: float = 24.0, td_lnstd: float = 0.15):
        if beta_std < 0 or td_lnstd < 0 or td_mean <= 0:
            raise ValueError("need beta_std ≥ 0, td_lnstd ≥ 0, td_mean > 0")
        self.counts, self.nu_ref = counts, float(nu_ref)
        self.beta_mean, self.beta_std = float(beta_mean), float(beta_std)
        self.td_mean, self.td_lnstd = float(td_mean), float(td_lnstd)

    @classmethod
    def from_d3000(cls, d3000: float, nu_ref: float, slope: float, s_min: float, s_max: float,
                   s_cal: float | None = None, **kw) -> DustyPopulation:
        cl = d3000 * 2 * np.pi / (3000 * 3001) / uk_per_jy_sr(nu_ref) ** 2
        return cls(PowerLawCounts.from_power(cl, slope, s_min, s_max, s_cal), nu_ref, **kw)

    def _draw_params(self, n, rng):
        beta = rng.normal(self.beta_mean, self.beta_std, n)
        td = self.td_mean * np.exp(rng.normal(0.0, self.td_lnstd, n))
        return {"beta": beta, "t_dust": td}

    def flux(self, cat: SourceCatalog, nu_ghz: float) -> np.ndarray:
        p = cat.params
        return cat.s_ref * mbb_flux_ratio(nu_ghz, self.nu_ref, p["beta"], p["t_dust"])

    def _sed_moment(self, nu_a, nu_b, nodes: int = 48) -> float:
        """E[ρ_a ρ_b] over the β and ln T_d scatter (Gauss–Hermite quadrature)."""
        z, w = np.polynomial.hermite_e.hermegauss(nodes)
        w = w / w.sum()
        beta = self.beta_mean + self.beta_std * z[:, None]
        td = self.td_mean * np.exp(self.td_lnstd * z[None, :])
        ra = mbb_flux_ratio(nu_a, self.nu_ref, beta, td)
        rb = mbb_flux_ratio(nu_b, self.nu_ref, beta, td)
        return float(np.einsum("i,j,ij->", w, w, ra * rb))
