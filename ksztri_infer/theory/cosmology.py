"""Background cosmology, linear matter power and electron densities.

Background quantities come from :mod:`astropy.cosmology` (``Planck18`` by default); the
linear matter power spectrum P_m(k, z) comes from CAMB. The default Planck18 cosmology
reads a shipped table (``data/planck18_linear.npz``, made by
``scripts/make_theory_tables.py``), so it needs no CAMB run; any other cosmology runs
CAMB once (:func:`camb_linear_table`).

Where these enter the templates: ``docs/theory.md``.

Units: k in 1/Mpc (no h), P in Mpc³, χ in Mpc, H in km/s/Mpc, c in km/s, ℓ-indexed C_ℓ in
μK². Velocities in km/s.
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from ..readers import InputError, load_npz

__all__ = [
    "C_KM_S",
    "SIGMA_T_MPC2",
    "Cosmology",
    "default_cosmology",
    "camb_linear_table",
    "load_linear_table",
]

C_KM_S = 299792.458
# Thomson cross-section in Mpc² and proton mass; constants from astropy (no hard-coded values)
_DATA = Path(__file__).resolve().parent / "data"
DEFAULT_TABLE = _DATA / "planck18_linear.npz"


def _constants():
    from astropy import constants as const
    from astropy import units as u

    sigma_t = const.sigma_T.to(u.Mpc**2).value
    m_h = (const.m_p + const.m_e).to(u.kg).value  # hydrogen atom mass (binding energy neglected)
    return sigma_t, m_h


SIGMA_T_MPC2, _M_H_KG = _constants()
# He/H mass ratio as used by CAMB (m_He4 / m_H)
HE_H_MASS_RATIO = 3.9715


def load_linear_table(path=DEFAULT_TABLE) -> dict:
    """Read a linear-theory table (npz, ``allow_pickle=False``); see the make script."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"linear table {path} does not exist (run scripts/make_theory_tables.py)")
    out = load_npz(path, "linear table", keys=("k", "z", "pk"))
    k, z, pk = (np.asarray(out[n], dtype=float) for n in ("k", "z", "pk"))
    finite = all(np.all(np.isfinite(a)) for a in (k, z, pk))
    if (not finite or k.ndim != 1 or z.ndim != 1 or pk.shape != (z.size, k.size) or np.any(pk <= 0)
            or np.any(np.diff(k) <= 0) or np.any(k <= 0) or np.any(np.diff(z) <= 0)):
        raise InputError(f"linear table {path}: k > 0 and z must increase and pk must be finite, "
                         "positive, with shape (n_z, n_k)")
    out["k"], out["z"], out["pk"] = k, z, pk
    try:
        out["params"] = json.loads(str(out["params"])) if "params" in out else {}
    except ValueError as exc:
        raise InputError(f"linear table {path}: its 'params' is not JSON ({exc})") from exc
    return out


def camb_linear_table(params: dict, kmax: float = 60.0, zmax: float = 30.0, nk: int = 500) -> dict:
    """Run CAMB for ``params`` (camb.set_params keywords) and return a linear table dict."""
    import camb

    zs = np.concatenate([np.linspace(0.0, 6.0, 25), np.linspace(6.5, zmax, 48)])
    pars = camb.set_params(**params)
    pars.set_matter_power(redshifts=list(zs[::-1]), kmax=kmax)
    res = camb.get_results(pars)
    k, z_out, pk = res.get_linear_matter_power_spectrum(hubble_units=False, k_hunit=False)
    order = np.argsort(z_out)
    kk = np.geomspace(1e-5, kmax * 0.95, nk)
    pk_i = np.array([np.exp(np.interp(np.log(kk), np.log(k), np.log(pk[i]))) for i in order])
    return dict(k=kk, z=np.asarray(z_out)[order], pk=pk_i, params=dict(params))


class Cosmology:
    """Background (astropy) + linear P_m(k, z) (table) + electron densities.

    Parameters
    ----------
    astropy_cosmo : an ``astropy.cosmology`` FLRW instance (default ``Planck18``).
    table : dict from :func:`load_linear_table` / :func:`camb_linear_table` (default: the
        shipped Planck18 table).
    y_he : primordial helium mass fraction Y_p (default 0.2454, the Planck 2018 BBN value).
    """

    def __init__(self, astropy_cosmo=None, table: dict | None = None, y_he: float = 0.2454):
        if astropy_cosmo is None:
            from astropy.cosmology import Planck18

            astropy_cosmo = Planck18
        if not 0.0 <= y_he < 1.0:
            raise ValueError(f"y_he must be in [0, 1), got {y_he!r}")
        self.astropy = astropy_cosmo
        self.table = load_linear_table() if table is None else table
        self.y_he = float(y_he)
        self._k = np.asarray(self.table["k"], dtype=float)
        self._z = np.asarray(self.table["z"], dtype=float)
        self._lnpk = np.log(np.asarray(self.table["pk"], dtype=float))
        # background on a fine grid, splined (astropy calls are slow per point)
        # H(z) = H0 E(z) from astropy (vectorised efunc, includes massive neutrinos and
        # radiation); χ = ∫ c/H dz by the cumulative trapezoid on a fine grid (relative error
        # < 1e-7; tests compare with astropy's comoving_distance).
        zz = np.concatenate([np.linspace(0, 10, 20001), np.linspace(10.0005, 200, 40000)])
        hz = float(self.astropy.H0.value) * np.asarray(self.astropy.efunc(zz), dtype=float)
        inv = C_KM_S / hz
        chi = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(zz))])
        self._zz = zz
        self._chi = CubicSpline(zz[::10], chi[::10])
        self._H = CubicSpline(zz[::10], hz[::10])

    # ---- background -------------------------------------------------------------------
    def H(self, z):
        """Hubble rate H(z) [km/s/Mpc]."""
        return self._H(np.asarray(z, dtype=float))

    def chi(self, z):
        """Comoving distance χ(z) [Mpc] (flat universe: also the transverse distance)."""
        return self._chi(np.asarray(z, dtype=float))

    def dchi_dz(self, z):
        """c/H(z) [Mpc]."""
        return C_KM_S / self.H(z)

    # ---- linear matter power ----------------------------------------------------------
    def pk_lin(self, k, z=0.0):
        """Linear P_m(k, z) [Mpc³] for k [1/Mpc]; log-log interpolation, power laws beyond.

        Below the table's k_min, P ∝ k^{n_s} (primordial slope); above k_max, the last
        log-slope is continued.
        """
        k = np.asarray(k, dtype=float)
        z = float(z)
        if z < self._z[0] or z > self._z[-1]:
            raise ValueError(
                f"z = {z} outside the linear table's range [{self._z[0]}, {self._z[-1]}]"
            )
        j = int(np.clip(np.searchsorted(self._z, z) - 1, 0, self._z.size - 2))
        t = (z - self._z[j]) / (self._z[j + 1] - self._z[j])
        lnp = (1 - t) * self._lnpk[j] + t * self._lnpk[j + 1]
        lk = np.log(self._k)
        with np.errstate(divide="ignore"):
            lkq = np.log(np.maximum(k, 1e-300))
        out = np.interp(lkq, lk, lnp)
        s_lo = (lnp[1] - lnp[0]) / (lk[1] - lk[0])
        s_hi = (lnp[-1] - lnp[-2]) / (lk[-1] - lk[-2])
        out = np.where(lkq < lk[0], lnp[0] + s_lo * (lkq - lk[0]), out)
        out = np.where(lkq > lk[-1], lnp[-1] + s_hi * (lkq - lk[-1]), out)
        return np.where(k > 0, np.exp(out), 0.0)

    @cached_property
    def _growth_spline(self):
        # D(z) ∝ sqrt(P(k_ref, z)) at k_ref = 0.02/Mpc (massive-ν scale dependence < 0.1 %)
        kref = 0.02
        lnD = 0.5 * np.array([np.interp(np.log(kref), np.log(self._k), row) for row in self._lnpk])
        lna = -np.log1p(self._z)
        order = np.argsort(lna)
        return CubicSpline(lna[order], lnD[order])

    def growth(self, z):
        """Linear growth D(z)/D(0) from the table."""
        s = self._growth_spline
        z = np.asarray(z, dtype=float)
        return np.exp(s(-np.log1p(z)) - s(0.0))

    def growth_rate(self, z):
        """f(z) = d ln D / d ln a from the table's growth."""
        return self._growth_spline(-np.log1p(np.asarray(z, dtype=float)), 1)

    @cached_property
    def _vr_integral(self):
        # ∫ P_m(k, z) dk on the table's z grid (log-k trapezoid, power-law tails beyond)
        lk = np.linspace(np.log(1e-6), np.log(60.0), 3000)
        k = np.exp(lk)
        return np.array([np.trapezoid(self.pk_lin(k, zi) * k, lk) for zi in self._z])

    def sigma_vr2(self, z):
        """Linear 1D (radial) velocity variance σ²_vr = (f a H)²/(6π²) ∫ P_m(k, z) dk [(km/s)²]."""
        z = np.asarray(z, dtype=float)
        if np.any(z < self._z[0]) or np.any(z > self._z[-1]):
            raise ValueError(f"z outside the linear table's range [{self._z[0]}, {self._z[-1]}]")
        integ = np.exp(np.interp(z, self._z, np.log(self._vr_integral)))
        fah = self.growth_rate(z) * self.H(z) / (1 + z)
        return fah**2 * integ / (6 * np.pi**2)

    # ---- electrons --------------------------------------------------------------------
    @property
    def f_he(self) -> float:
        """Helium-to-hydrogen number ratio n_He/n_H = Y_p / (m_He/m_H (1 − Y_p))."""
        return self.y_he / (HE_H_MASS_RATIO * (1.0 - self.y_he))

    @property
    def n_h0(self) -> float:
        """Comoving hydrogen number density today [1/Mpc³]: ρ_b0 (1 − Y_p) / m_H."""
        from astropy import units as u

        rho_b = (self.astropy.Ob0 * self.astropy.critical_density0).to(u.kg / u.Mpc**3).value
        return rho_b * (1.0 - self.y_he) / _M_H_KG

    def cmb_tt_lensed(self) -> np.ndarray:
        """Lensed CMB TT C_ℓ [μK²], ℓ-indexed from 0, from the table (needs ``cl_tt_lensed``)."""
        if "cl_tt_lensed" not in self.table:
            raise ValueError("this linear table has no cl_tt_lensed array")
        return np.asarray(self.table["cl_tt_lensed"], dtype=float)

    @property
    def T_cmb_uK(self) -> float:
        """CMB temperature today [μK]."""
        return float(self.astropy.Tcmb0.value) * 1e6


_DEFAULT = None


def default_cosmology() -> Cosmology:
    """The shared Planck18 :class:`Cosmology` (built once per process)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Cosmology()
    return _DEFAULT
