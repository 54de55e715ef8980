"""The kSZ-trispectrum quadratic estimator K_L (Smith & Ferraro 2017).

See ``docs/estimator.md``, "The K estimator".

    K^{AB}_L = N^{AB}_L ∫ d²l/(2π)² W^A_l W^B_{L−l} T^A_l T^B_{L−l}
    (N^{AB}_L)^{-1} = ∫ d²l/(2π)² u_l u_{L−l} W^A_l W^B_{L−l}

with W^X_l = u_l / C^{tot,X}_l on lmin ≤ |l| ≤ lmax (0 outside and on Fourier-masked
modes), u_l = sqrt(C^pkSZ_l). K has unit response to a modulation field with mode
coupling f^K = u_l u_{L−l} (for T = g·sqrt(1+τ), K̂ → τ at L ≪ l); K is dimensionless.
One estimate costs 2 inverse + 1 forward transform of the working grid.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from scipy.integrate import trapezoid

from ..conventions import CONVENTIONS, check_convention
from ..flatsky.spectra import check_spectrum
from . import kernels as kn
from .base import QuadraticEstimator, array_token

__all__ = ["KEstimator", "CONVENTIONS"]


class KEstimator(QuadraticEstimator):
    """Unit-response K estimator for legs A, B.

    Parameters
    ----------
    geometry : HarmonicBackend
        Grid of the input harmonic maps (e.g. a FlatSkyGeometry; ``docs/harmonic_backend.md``).
    cl_pksz : array
        Assumed reionization-kSZ spectrum C^pkSZ_ℓ (μK², ℓ-indexed), u = sqrt(C^pkSZ).
    cl_tot : array
        Total (beam-deconvolved) power of leg A (μK², ℓ-indexed), > 0 on [lmin, lmax].
    lmin, lmax : float
        Range of CMB multipoles used.
    cl_tot_b : array, optional
        Total power of leg B (default: leg A's).
    Lmax : float, optional
        Largest output multipole (default lmax); sets the alias-free working grid.
    fourier_mask : bool array (input half plane), optional
        Modes to keep (e.g. ``geometry.fourier_mask()``).
    crop : bool
        Work on the smallest alias-free grid (default True).
    """

    kind = "K"

    def __init__(self, geometry, cl_pksz, cl_tot, lmin, lmax, cl_tot_b=None, Lmax=None,
                 fourier_mask=None, crop=True):
        super().__init__(geometry, cl_tot, lmin, lmax, cl_tot_b, Lmax, fourier_mask, crop)
        cl_pksz = check_spectrum(cl_pksz, "cl_pksz", lmax)
        if np.any(cl_pksz < 0):
            raise ValueError("cl_pksz must be ≥ 0")
        seg = cl_pksz[int(np.ceil(lmin)) : int(np.floor(lmax)) + 1]
        if not np.any(seg > 0):
            raise ValueError(f"cl_pksz is zero everywhere in [{lmin}, {lmax}]")
        self.cl_pksz = cl_pksz
        lg = self.legs
        u = np.sqrt(lg.work.spectrum_on_factors(cl_pksz))
        tok = array_token(cl_pksz[: int(np.ceil(lmax)) + 1])
        self._u = kn.Factor(f"u[{tok}]", u)
        inv_a, inv_b = lg.inv_tot("a"), lg.inv_tot("b")
        self._wa = kn.Factor(f"W[{tok}|{lg.tok_a}]", u * inv_a.values)
        self._wb = self._wa if lg.same else kn.Factor(f"W[{tok}|{lg.tok_b}]", u * inv_b.values)

    @cached_property
    def weight_kernel(self):
        """g^K = W^A_l W^B_{L−l}."""
        return (kn.Term(self._wa, self._wb),)

    @cached_property
    def coupling_kernel(self):
        """f^K = u_l u_{L−l}."""
        return (kn.Term(self._u, self._u),)

    @property
    def filter_a(self) -> np.ndarray:
        """W^A on the input grid's half plane (1/μK)."""
        return self.work.transfer_harm(self.work.factors_on_grid(self._wa.values), self.geometry)

    @property
    def filter_b(self) -> np.ndarray:
        """W^B on the input grid's half plane (1/μK)."""
        return self.work.transfer_harm(self.work.factors_on_grid(self._wb.values), self.geometry)

    # ------------------------------------------------------------ conventions
    def convention_factor(self, convention: str = "unit", beam=None, f_ell=None) -> np.ndarray:
        """Per-L factor c_L with K_convention = c_L K_unit (C^KK converts by c_L²).

        Conventions are those of :mod:`ksztri_infer.conventions`. ``filter``: K divided by
        ∫ d²l/(2π)² W^A_l W^B_{L−l} (exact convolution), i.e. c = 1/(N F). ``r24_act``: K
        divided by F̄ = ∫ W_l² B_l² F_l d ln l; ``r24_spt``: by F̄ = ∫ l dl/2π W_l² B_l² F_l
        (W of leg A, B_ℓ = ``beam`` and F_ℓ = ``f_ell``, both ℓ-indexed, default 1), i.e.
        c = 1/(N F̄). Returned on the input grid, 0 beyond Lmax.
        """
        check_convention(convention)
        norm = self.norm
        if convention == "unit":
            return np.where(norm != 0, 1.0, 0.0)
        if convention == "filter":
            f = kn.integrate(self.work, self.weight_kernel)
            f = self.legs.to_input(f).real
            denom = norm * f
        else:
            lo, hi = int(np.ceil(self.lmin)), int(np.floor(self.lmax))
            ell = np.arange(lo, hi + 1, dtype=float)
            w = np.sqrt(self.cl_pksz[lo : hi + 1]) / self.legs.cl_tot_a[lo : hi + 1]
            b = np.ones_like(ell) if beam is None else check_spectrum(beam, "beam", hi)[lo : hi + 1]
            fl = np.ones_like(ell) if f_ell is None else check_spectrum(f_ell, "f_ell", hi)[lo : hi + 1]
            measure = 1.0 / ell if convention == "r24_act" else ell / (2 * np.pi)
            fbar = trapezoid(w**2 * b**2 * fl * measure, ell)
            denom = norm * fbar
        out = np.zeros_like(norm)
        ok = denom != 0
        out[ok] = 1.0 / denom[ok]
        return out
