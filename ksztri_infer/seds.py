"""Frequency dependence of the sky components, in CMB thermodynamic temperature units.

Conventions
-----------
* Frequencies in GHz, temperatures in K, flux densities in Jy, intensities in Jy/sr.
* Maps are in μK_CMB: a small intensity ΔI_ν (Jy/sr) is ΔT = ΔI_ν / (dB_ν/dT)|_{T_CMB}.
* SEDs are evaluated at the band centre (delta-function bandpasses).
* T_CMB = 2.7255 K (Fixsen 2009). Physical constants from ``astropy.constants``.
"""

from __future__ import annotations

import numpy as np
from astropy import constants as const

__all__ = [
    "T_CMB",
    "dbdt",
    "uk_per_jy_sr",
    "planck_bnu",
    "tsz_sed",
    "radio_flux_ratio",
    "mbb_flux_ratio",
    "cib_sed_cmb",
]

T_CMB = 2.7255  # K, Fixsen (2009)
_H = const.h.si.value
_K = const.k_B.si.value
_C = const.c.si.value
_JY = 1e-26  # W m^-2 Hz^-1


def _nu_hz(nu_ghz) -> np.ndarray:
    nu = np.asarray(nu_ghz, dtype=float)
    if np.any(~np.isfinite(nu)) or np.any(nu <= 0):
        raise ValueError(f"frequency nu_ghz must be positive and finite, got {nu_ghz!r}")
    return nu * 1e9


def planck_bnu(nu_ghz, t_k) -> np.ndarray:
    """Planck intensity B_ν(T) in Jy/sr."""
    nu = _nu_hz(nu_ghz)
    t = np.asarray(t_k, dtype=float)
    x = _H * nu / (_K * t)
    return 2 * _H * nu**3 / _C**2 / np.expm1(x) / _JY


def dbdt(nu_ghz, t_cmb: float = T_CMB) -> np.ndarray:
    """dB_ν/dT at T_CMB in Jy/sr per K_CMB (≈ 3.9e8 at 150 GHz, 5.8e7 at 545 GHz)."""
    nu = _nu_hz(nu_ghz)
    x = _H * nu / (_K * t_cmb)
    return 2 * _K * nu**2 / _C**2 * x**2 * np.exp(x) / np.expm1(x) ** 2 / _JY


def uk_per_jy_sr(nu_ghz) -> np.ndarray:
    """μK_CMB per Jy/sr at ``nu_ghz`` (the inverse of :func:`dbdt`, times 1e6)."""
    return 1e6 / dbdt(nu_ghz)


def tsz_sed(nu_ghz) -> np.ndarray:
    """Non-relativistic tSZ spectral function f(x) = x coth(x/2) − 4, x = hν/(k T_CMB).

    ΔT/T_CMB = f(x) y (Sunyaev & Zeldovich 1972); f < 0 below 217 GHz, ≈ 0 at 217.
    """
    x = _H * _nu_hz(nu_ghz) / (_K * T_CMB)
    return x / np.tanh(x / 2) - 4.0


def radio_flux_ratio(nu_ghz, nu_ref_ghz, alpha) -> np.ndarray:
    """S_ν / S_ref = (ν/ν_ref)^α for a power-law (synchrotron) source of index α."""
    return (_nu_hz(nu_ghz) / _nu_hz(nu_ref_ghz)) ** np.asarray(alpha, dtype=float)


def mbb_flux_ratio(nu_ghz, nu_ref_ghz, beta, t_dust) -> np.ndarray:
    """S_ν / S_ref for a modified blackbody S_ν ∝ ν^β B_ν(T_d) (observed-frame T_d in K)."""
    nu, nu0 = _nu_hz(nu_ghz), _nu_hz(nu_ref_ghz)
    t = np.asarray(t_dust, dtype=float)
    b = np.asarray(beta, dtype=float)
    x, x0 = _H * nu / (_K * t), _H * nu0 / (_K * t)
    return (nu / nu0) ** (b + 3) * np.expm1(x0) / np.expm1(x)


def cib_sed_cmb(nu_ghz, nu_ref_ghz, beta: float = 1.2, t_cib: float = 24.0) -> np.ndarray:
    """CIB SED in CMB temperature units, normalised to 1 at ``nu_ref_ghz``.

    f_CIB(ν) ∝ ν^{3+β} / (e^{hν/kT_CIB} − 1) · (dB/dT|_{T_CMB})⁻¹ (``docs/preprocess.md``, "SEDs"; β = 1.2,
    T_CIB = 24 K follow the SO forecasts, Ade et al. 2019).
    """
    return mbb_flux_ratio(nu_ghz, nu_ref_ghz, beta, t_cib) * dbdt(nu_ref_ghz) / dbdt(nu_ghz)
