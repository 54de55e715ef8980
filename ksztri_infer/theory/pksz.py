"""Redshift-resolved kSZ power: patchy (reionization) and late-time models, dC_ℓ/dz.

Every model has ``dcl_dz(ell, z) -> (n_z, n_ell)`` [μK² per unit redshift, raw C_ℓ],
``cl(ell)`` (its z integral), ``d3000()`` (D_3000 = 3000·3001 C_3000/2π [μK²]) and
``z_support() -> (z_lo, z_hi)`` (outside it dC/dz is negligible). Separable models
(dC_ℓ/dz = S_ℓ p(z)) also expose ``shape(ell)`` and ``kernel(z)`` (∫ p dz = 1).
Equations and the models' Δz responses: ``docs/theory.md``, "kSZ models".

Models
------
* :class:`SPTPatchyKSZ` — the phenomenological model used by SPT (Reichardt et al. 2021):
  flat in D_ℓ, amplitude D_3000 = 2.03 [(1 + z_mid)/11 − 0.12] (Δz_BH/1.05)^0.51 μK² (the
  Battaglia et al. 2013 scaling), and a Gaussian redshift kernel around z_mid.
  *Convention*: in Battaglia et al. (2013) and SPT the duration Δz_BH is z(x_e = 0.25) −
  z(x_e = 0.75) (the SPT-3G trispectrum paper calls it Δz_re,50), *not* z_10 − z_90. We
  therefore evaluate the formula at Δz_BH = history.duration('25-75') (= Δz/2 for the
  symmetric tanh). The kernel width is σ_z = Δz/(2 Φ⁻¹(0.9)) = Δz/2.563: the Gaussian is
  dx_e/dz of an erf-shaped history with the same z_10 − z_90. Its C^KK scales as
  Δz^(2·0.51 − 1) ≈ Δz^0 ("velocity dilution only"); the templates' default rescales its
  amplitude to simulations (:mod:`~ksztri_infer.theory.calibration`).
* :class:`VisibilityPatchyKSZ` — built from x_e(z): randomly placed ionized bubbles of
  comoving radius R (Gruzinov & Hu 1998) moving with the linear bulk flow,

      dC_ℓ/dz = T_CMB² (σ_T n_H0 (1 + f_He))² (c/H) (1 + z)⁴ e^{−2τ(z)} / χ²
                · (σ²_vr(z)/c²) · b · x̄(1 − x̄) V_R W²(ℓR/χ),

  with W(y) = 3 (sin y − y cos y)/y³ the top-hat window, V_R = 4πR³/3 and e^{−τ} the
  visibility damping. Free parameters: ``bubble_radius`` R [Mpc] (default 5),
  ``radius_growth`` γ with R(x̄) = R (2x̄)^γ (bubbles grow as reionization proceeds; 0 =
  fixed), and an amplitude factor ``b`` (default 1) for the unmodelled density-ionization
  correlations. The velocity variance is linear theory, σ²_vr = (faH)²/(6π²) ∫ P_m dk.
* :class:`LateKSZ` — late-time (post-reionization) kSZ for z < z_max (default 6):
  dC_ℓ/dz = (2π/ℓ(ℓ+1)) D_3000 (ℓ/3000)^α p(z), with p(z) the linear Ostriker–Vishniac
  kernel at ℓ = 3000, p ∝ (c/H)(1+z)⁴ e^{−2τ} (n_e/n_H)² σ²_vr P_m(3000/χ, z)/χ², normalised
  on [z_min, z_max]; D_3000 and α are free (any other kernel can be passed as a callable).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtri

from .cosmology import C_KM_S, SIGMA_T_MPC2, Cosmology, default_cosmology
from .peta import _gl
from .reionization import TanhHistory, helium_second_fraction, optical_depth

__all__ = [
    "battaglia_d3000",
    "SPTPatchyKSZ",
    "VisibilityPatchyKSZ",
    "LateKSZ",
    "dl_to_cl",
]

_Z90 = float(ndtri(0.9))


def dl_to_cl(ell, dl):
    """C_ℓ = 2π D_ℓ / (ℓ(ℓ+1)) (0 at ℓ = 0)."""
    ell = np.asarray(ell, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ell > 0, 2 * np.pi * np.asarray(dl) / (ell * (ell + 1)), 0.0)


def _ell(ell):
    ell = np.asarray(ell, dtype=float)
    if ell.ndim != 1 or np.any(~np.isfinite(ell)) or np.any(ell < 0):
        raise ValueError("ell must be a 1D array of non-negative multipoles")
    return ell


def _zarr(z):
    z = np.atleast_1d(np.asarray(z, dtype=float))
    if z.ndim != 1 or np.any(~np.isfinite(z)) or np.any(z < 0):
        raise ValueError("z must be a 1D array of non-negative redshifts")
    return z


def battaglia_d3000(z_mid: float, dz_25_75: float, amp: float = 2.03, slope: float = 0.51) -> float:
    """D_3000 [μK²] = amp [(1 + z_mid)/11 − 0.12] (Δz_25−75/1.05)^slope (Battaglia+13, SPT)."""
    if dz_25_75 <= 0:
        raise ValueError(f"dz_25_75 must be > 0, got {dz_25_75!r}")
    return float(amp * ((1 + z_mid) / 11.0 - 0.12) * (dz_25_75 / 1.05) ** slope)


class _Base:
    def cl(self, ell, n_z: int = 256):
        """C_ℓ [μK²] = ∫ dz dC_ℓ/dz (Gauss–Legendre on z_support)."""
        ell = _ell(ell)
        lo, hi = self.z_support()
        x, w = _gl(n_z)
        z = 0.5 * (hi - lo) * x + 0.5 * (hi + lo)
        return 0.5 * (hi - lo) * (w @ self.dcl_dz(ell, z))

    def d3000(self) -> float:
        return float(3000 * 3001 / (2 * np.pi) * self.cl(np.array([3000.0]))[0])


class _Separable(_Base):
    def dcl_dz(self, ell, z):
        return self.kernel(_zarr(z))[:, None] * self.shape(_ell(ell))[None, :]

    def cl(self, ell, n_z: int = 256):
        return self.shape(_ell(ell)) * self.kernel_integral(n_z)

    def kernel_integral(self, n_z: int = 256) -> float:
        lo, hi = self.z_support()
        x, w = _gl(n_z)
        return float(0.5 * (hi - lo) * (w @ self.kernel(0.5 * (hi - lo) * x + 0.5 * (hi + lo))))


class SPTPatchyKSZ(_Separable):
    """SPT-style patchy kSZ: flat D_ℓ, Battaglia D_3000, Gaussian kernel (module doc).

    ``history``: a :class:`TanhHistory` (z_mid, Δz = z_10 − z_90, A_z). ``d3000``: override
    the Battaglia amplitude [μK²]. ``ell_shape``: optional callable ℓ → D_ℓ/D_3000
    (default 1, flat).
    """

    def __init__(self, history: TanhHistory, d3000: float | None = None, ell_shape=None):
        self.history = history
        self.sigma_z = history.dz / (2 * _Z90)
        self._d3000 = (
            battaglia_d3000(history.z_mid, history.duration("25-75")) if d3000 is None
            else float(d3000)
        )
        if self._d3000 <= 0:
            raise ValueError(f"d3000 must be > 0 (got {self._d3000:.3g}; z_mid too low?)")
        self.ell_shape = ell_shape
        lo = max(history.z_mid - 8 * self.sigma_z, 0.0)
        # the Gaussian is truncated at z = 0 and renormalised there
        self._lo, self._hi = lo, history.z_mid + 8 * self.sigma_z
        from scipy.special import ndtr

        self._norm = float(ndtr(8.0) - ndtr((lo - history.z_mid) / self.sigma_z))

    def z_support(self):
        return self._lo, self._hi

    def kernel(self, z):
        z = _zarr(z)
        g = np.exp(-0.5 * ((z - self.history.z_mid) / self.sigma_z) ** 2)
        g /= np.sqrt(2 * np.pi) * self.sigma_z * self._norm
        return np.where((z >= self._lo) & (z <= self._hi), g, 0.0)

    def shape(self, ell):
        ell = _ell(ell)
        dl = self._d3000 * (np.ones_like(ell) if self.ell_shape is None else self.ell_shape(ell))
        return dl_to_cl(ell, dl)

    def d3000(self) -> float:
        s = 1.0 if self.ell_shape is None else float(self.ell_shape(np.array([3000.0]))[0])
        return self._d3000 * s * self.kernel_integral()


class VisibilityPatchyKSZ(_Base):
    """Patchy kSZ from x_e(z) and the visibility function (bubble model, module doc).

    Parameters: ``history`` (x_e(z)), ``bubble_radius`` R [comoving Mpc], ``radius_growth``
    γ, ``b`` amplitude factor, ``cosmo``.
    """

    def __init__(self, history: TanhHistory, bubble_radius: float = 5.0,
                 radius_growth: float = 0.0, b: float = 1.0, cosmo: Cosmology | None = None,
                 x_floor: float = 1e-5):
        if not bubble_radius > 0:
            raise ValueError(f"bubble_radius must be > 0, got {bubble_radius!r}")
        if not b > 0:
            raise ValueError(f"b must be > 0, got {b!r}")
        self.history = history
        self.R = float(bubble_radius)
        self.gamma = float(radius_growth)
        self.b = float(b)
        self.cosmo = default_cosmology() if cosmo is None else cosmo
        self.x_floor = float(x_floor)
        # velocity variance and τ on a grid (smooth, interpolated)
        self._zg = np.linspace(0.0, 30.0, 601)
        self._svr2 = self.cosmo.sigma_vr2(self._zg)
        self._tau = optical_depth(history, self._zg, cosmo=self.cosmo)

    def z_support(self):
        lo = float(self.history.z_at(1 - self.x_floor))
        hi = float(self.history.z_at(self.x_floor))
        return max(lo, 0.01), min(hi, 29.9)

    def radius(self, z):
        """Bubble radius R(x̄(z)) [Mpc]."""
        x = self.history.xe(z)
        return self.R * np.maximum(2 * x, 1e-12) ** self.gamma

    def dcl_dz(self, ell, z):
        ell, z = _ell(ell), _zarr(z)
        c = self.cosmo
        x = self.history.xe(z)
        chi = c.chi(z)
        R = self.radius(z)
        pref = (c.T_cmb_uK * SIGMA_T_MPC2 * c.n_h0 * (1 + c.f_he)) ** 2
        svr2 = np.interp(z, self._zg, self._svr2) / C_KM_S**2
        tau = np.interp(z, self._zg, self._tau)
        radial = pref * c.dchi_dz(z) * (1 + z) ** 4 * np.exp(-2 * tau) / chi**2 * svr2
        radial *= self.b * x * (1 - x) * (4 * np.pi / 3) * R**3
        y = ell[None, :] * (R / chi)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            win = np.where(y > 1e-3, 3 * (np.sin(y) - y * np.cos(y)) / y**3, 1 - y**2 / 10)
        return radial[:, None] * win**2


class LateKSZ(_Separable):
    """Late-time kSZ for z < z_max: D_3000 (ℓ/3000)^α in D_ℓ, OV-shaped kernel (module doc)."""

    def __init__(self, d3000: float = 2.0, alpha: float = 0.0, z_max: float = 6.0,
                 z_min: float = 0.05, kernel=None, cosmo: Cosmology | None = None):
        if not d3000 > 0:
            raise ValueError(f"d3000 must be > 0, got {d3000!r}")
        if not 0 <= z_min < z_max:
            raise ValueError(f"need 0 ≤ z_min < z_max, got z_min={z_min!r}, z_max={z_max!r}")
        self._d3000, self.alpha = float(d3000), float(alpha)
        self.z_min, self.z_max = float(z_min), float(z_max)
        self.cosmo = default_cosmology() if cosmo is None else cosmo
        zg = np.linspace(self.z_min, self.z_max, 600)
        if kernel is None:
            c = self.cosmo
            full = TanhHistory(z_mid=max(self.z_max + 3.0, 9.0), dz=1.0)
            tau = optical_depth(full, zg, cosmo=c)
            ne = 1 + c.f_he + c.f_he * helium_second_fraction(zg)
            chi = c.chi(zg)
            pk = np.array([c.pk_lin(3000.0 / ch, zi) for ch, zi in zip(chi, zg, strict=True)])
            p = c.dchi_dz(zg) * (1 + zg) ** 4 * np.exp(-2 * tau) * ne**2
            p *= c.sigma_vr2(zg) * pk / chi**2
        else:
            p = np.asarray(kernel(zg), dtype=float)
            if p.shape != zg.shape or np.any(~np.isfinite(p)) or np.any(p < 0):
                raise ValueError("kernel must return finite non-negative values for z arrays")
        p = p / np.trapezoid(p, zg)
        self._zg, self._p = zg, p

    def z_support(self):
        return self.z_min, self.z_max

    def kernel(self, z):
        z = _zarr(z)
        return np.interp(z, self._zg, self._p, left=0.0, right=0.0)

    def shape(self, ell):
        ell = _ell(ell)
        return dl_to_cl(ell, self._d3000 * (np.maximum(ell, 1e-30) / 3000.0) ** self.alpha)

    def d3000(self) -> float:
        return self._d3000 * self.kernel_integral()
