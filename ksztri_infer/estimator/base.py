"""Common machinery of the quadratic estimators: legs, working grid, normalisation.

A quadratic estimator of a field x from legs A and B (harmonic maps T^A, T^B) is

    x̂_L = N^x_L ∫ d²l/(2π)² g^x(l, L−l) T^A_l T^B_{L−l},     (N^x_L)^{-1} = ∫ g^x f^x,

with ``g`` its weight kernel and ``f`` the mode coupling of x, ⟨T_l T_{L−l}⟩ = f x_L, so that
x̂ has unit response to x. Both kernels are separable (see :mod:`.kernels`); every
normalisation, response and N0 is the geometry's ``kernel_integral`` of a kernel (on the
flat grid an exact FFT convolution on the working grid). The estimators use the geometry
only through the harmonic-backend protocol (``docs/harmonic_backend.md``).

The working grid (``geometry.estimator_grid``) is, on the flat sky, the input patch on
the smallest FFT-friendly grid that holds |l| ≤ lmax and leaves the output L ≤ Lmax free
of aliasing (Nyquist ≥ lmax + Lmax/2); outputs are returned on the input grid, zero
beyond Lmax.
"""

from __future__ import annotations

import hashlib
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np

from ..flatsky.spectra import check_spectrum
from ..harmonic import HarmonicBackend, is_backend
from . import kernels as kn

__all__ = ["QuadraticEstimator", "Legs", "Estimator"]


def array_token(*arrays) -> str:
    """A short digest of arrays' shapes and bytes: the name of a kernel factor, so that
    equal factors are recognised (and cached) by name."""
    h = hashlib.sha1()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:10]


@runtime_checkable
class Estimator(Protocol):
    """The interface every estimator of the package offers (plain and hardened).

    Spectra of :meth:`n0_work` are keyword-only, so an estimator passed by position is
    never mistaken for a spectrum. :meth:`fingerprint` identifies everything that changes
    the estimate (kind, filters, ℓ range, Fourier mask, Lmax, hardening, input and
    working grids): cache keys and template matching use it.
    """

    kind: str

    @property
    def geometry(self) -> HarmonicBackend: ...

    @property
    def work(self) -> HarmonicBackend: ...

    @property
    def norm_work(self) -> np.ndarray: ...

    def filter_leg(self, t_harm, leg: str = "a", name: str = "map", cache=None) -> dict: ...

    def combine(self, maps_a: dict, maps_b: dict, modes=None) -> np.ndarray: ...

    def reconstruct_work(self, ta, tb=None) -> np.ndarray: ...

    def reconstruct(self, ta, tb=None) -> np.ndarray: ...

    def n0_work(self, other=None, *, cl_ac=None, cl_bd=None, cl_ad=None, cl_bc=None) -> np.ndarray: ...

    def n0(self, other=None, *, cl_ac=None, cl_bd=None, cl_ad=None, cl_bc=None) -> np.ndarray: ...

    def fingerprint(self) -> str: ...


def grid_token(geometry: HarmonicBackend) -> str:
    """Shape and pixel size of a grid, for fingerprints (``geometry.grid_token``)."""
    return geometry.grid_token


def kernel_token(kernel) -> str:
    """Content of a kernel (factor names, monomials, weights), for fingerprints."""
    # lcasimir enters only when set, so the flat estimators' fingerprints are unchanged
    parts = [f"{t.left.name}{t.left.mono}|{t.right.name}{t.right.mono}|{t.lmono}|{t.weight!r}"
             + (f"|c{t.lcasimir}" if getattr(t, "lcasimir", 0) else "")
             + (f"|d{t.dot}" if getattr(t, "dot", (0, 0)) != (0, 0) else "")
             for t in kernel]
    return ";".join(parts)


class Legs:
    """The two legs' filters on a working grid: range/Fourier-mask indicator and 1/C^tot.

    Parameters are validated here, once, for every estimator.
    """

    def __init__(self, geometry: HarmonicBackend, cl_tot, lmin, lmax, cl_tot_b=None, Lmax=None,
                 fourier_mask=None, crop=True):
        if not is_backend(geometry):
            raise ValueError("geometry must be a harmonic backend such as FlatSkyGeometry, "
                             f"got {type(geometry).__name__}")
        for nm, v in (("lmin", lmin), ("lmax", lmax)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{nm} must be a finite multipole ≥ 0, got {v!r}")
        if lmin >= lmax:
            raise ValueError(f"lmin must be < lmax, got lmin={lmin}, lmax={lmax}")
        if lmax > geometry.nyquist:
            raise ValueError(
                f"lmax={lmax} exceeds the grid's Nyquist multipole {geometry.nyquist:.0f} "
                f"(pixel {geometry.res_arcmin} arcmin)"
            )
        Lmax = float(lmax if Lmax is None else Lmax)
        if not np.isfinite(Lmax) or Lmax <= 0:
            raise ValueError(f"Lmax must be a positive multipole, got {Lmax!r}")
        self.geometry = geometry
        self.lmin, self.lmax, self.Lmax = float(lmin), float(lmax), Lmax
        self.cl_tot_a = check_spectrum(cl_tot, "cl_tot", lmax, positive_range=(lmin, lmax))
        self.same = cl_tot_b is None
        self.cl_tot_b = (
            self.cl_tot_a
            if cl_tot_b is None
            else check_spectrum(cl_tot_b, "cl_tot_b", lmax, positive_range=(lmin, lmax))
        )
        self.work = geometry.estimator_grid(lmax, Lmax, crop)
        if fourier_mask is None:
            fm = np.ones(self.work.factor_lmap.shape, dtype=bool)
            fm_token = "none"
        else:
            fourier_mask = np.asarray(fourier_mask)
            if fourier_mask.shape != geometry.hshape:
                raise ValueError(
                    f"fourier_mask has shape {fourier_mask.shape}, expected {geometry.hshape}"
                )
            fm = geometry.transfer_harm(fourier_mask.astype(bool), self.work)
            fm_token = array_token(fourier_mask.astype(bool))
        self.fourier_mask = fm
        self.fourier_mask_input = None if fourier_mask is None else fourier_mask.astype(bool)
        self.crop = bool(crop)
        lw = self.work.factor_lmap
        self.in_range = (lw >= lmin) & (lw <= lmax) & fm
        self.out_mask = self.work.lmap <= Lmax
        base = f"{self.lmin:g}-{self.lmax:g}-{fm_token}"
        self.tok_a = array_token(self.cl_tot_a[: int(np.ceil(lmax)) + 1]) + base
        self.tok_b = self.tok_a if self.same else array_token(self.cl_tot_b[: int(np.ceil(lmax)) + 1]) + base
        self._factors = {}

    def inv_tot(self, leg: str) -> kn.Factor:
        """Factor χ(l)/C^tot(l) of a leg ('a' or 'b'): inverse-variance filter in range
        (computed once per distinct leg; the values are shared and never modified)."""
        key = "a" if leg == "a" or self.same else "b"
        if key not in self._factors:
            cl, tok = (self.cl_tot_a, self.tok_a) if key == "a" else (self.cl_tot_b, self.tok_b)
            vals = np.zeros(self.in_range.shape)
            sel = self.in_range
            vals[sel] = 1.0 / self.work.spectrum_on_factors(cl)[sel]
            self._factors[key] = kn.Factor(f"1/C[{tok}]", vals)
        return self._factors[key]

    def spectrum(self, cl, name: str, lmax: float | None = None) -> kn.Factor:
        """A named isotropic factor from an ℓ-indexed spectrum (or a 2D input-grid array)."""
        arr = np.asarray(cl, dtype=float)
        if arr.ndim == 2:
            if arr.shape != self.geometry.hshape:
                raise ValueError(f"{name} has shape {arr.shape}, expected {self.geometry.hshape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} contains NaN or inf")
            vals = self.geometry.transfer_harm(arr, self.work)
        else:
            arr = check_spectrum(arr, name, self.lmax if lmax is None else lmax)
            key = ("C", array_token(arr))
            if key not in self._factors:  # equal spectra (the four of an N0) evaluated once
                self._factors[key] = kn.Factor(f"C[{key[1]}]", self.work.spectrum_on_factors(arr))
            return self._factors[key]
        # named by content only, so equal spectra given under different roles share maps
        return kn.Factor(f"C[{array_token(arr)}]", vals)

    def to_work(self, h: np.ndarray, name: str) -> np.ndarray:
        """Validate an input-grid harmonic field and move it to the working grid."""
        h = self.geometry.check_harm(h, name)
        return self.geometry.transfer_harm(h, self.work)

    def to_input(self, h_work: np.ndarray) -> np.ndarray:
        """Working-grid field (already zero beyond Lmax) on the input grid."""
        return self.work.transfer_harm(h_work, self.geometry)


def _fill_leg_maps(est, factors, t_harm, name, cache=None) -> dict:
    """Add the maps of ``factors · t_harm`` missing from ``cache`` (one transfer, one FFT each)."""
    cache = {} if cache is None else cache
    missing = [f for f in factors if f.key not in cache]
    if missing:
        est.work.leg_maps(missing, est.legs.to_work(t_harm, name), cache=cache)
    return cache


class QuadraticEstimator:
    """Base class; subclasses set :attr:`weight_kernel` and :attr:`coupling_kernel`."""

    #: short name used in reports
    kind = "quadratic"

    def __init__(self, geometry, cl_tot, lmin, lmax, cl_tot_b=None, Lmax=None,
                 fourier_mask=None, crop=True):
        self.legs = Legs(geometry, cl_tot, lmin, lmax, cl_tot_b, Lmax, fourier_mask, crop)

    # ------------------------------------------------------------ structure
    @property
    def geometry(self) -> HarmonicBackend:
        return self.legs.geometry

    @property
    def work(self) -> HarmonicBackend:
        """The working grid (same patch, fewer or more pixels)."""
        return self.legs.work

    @property
    def lmin(self):
        return self.legs.lmin

    @property
    def lmax(self):
        return self.legs.lmax

    @property
    def Lmax(self):
        return self.legs.Lmax

    @property
    def weight_kernel(self) -> tuple:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def coupling_kernel(self) -> tuple:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def recon_kernel(self) -> tuple:
        """The weight kernel as the leg maps are multiplied (default :attr:`weight_kernel`;
        where that has symbolic ``dot`` powers, their Casimir expansion: map products carry
        no cancellation worth a spin-1 transform, ``docs/harmonic_backend.md``)."""
        return self.weight_kernel

    # ------------------------------------------------------- normalisation
    def _unit(self, integral: np.ndarray) -> np.ndarray:
        ok = self.legs.out_mask & (integral != 0)
        return np.divide(1.0, integral, out=np.zeros_like(integral), where=ok)

    @cached_property
    def norm_work(self) -> np.ndarray:
        """N^x_L = 1/∫ g^x f^x on the working grid (0 where undefined or L > Lmax)."""
        return self._unit(kn.integrate(self.work, kn.product(self.weight_kernel, self.coupling_kernel)))

    @property
    def norm(self) -> np.ndarray:
        """N^x_L on the input grid's half plane (0 beyond Lmax or where undefined)."""
        return self.legs.to_input(self.norm_work).real

    def response_work(self, coupling) -> np.ndarray:
        """Response of the unit-normalised estimator to a field with mode coupling ``coupling``:
        N^x ∫ g^x f^y, on the working grid."""
        return self.norm_work * kn.integrate(self.work, kn.product(self.weight_kernel, coupling))

    def response(self, other) -> np.ndarray:
        """Response to another estimator's field (its coupling kernel), on the input grid."""
        self._check_compatible(other)
        return self.legs.to_input(self.response_work(other.coupling_kernel)).real

    def _check_compatible(self, other):
        a, b = self.geometry, other.geometry
        if (a.grid_key, self.work.shape) != (b.grid_key, other.work.shape):
            raise ValueError(
                "estimators must share the input geometry and working grid (same lmax, Lmax)"
            )

    # ------------------------------------------------------- reconstruction
    def leg_factors(self, leg: str):
        """Distinct factors that multiply the map of leg ``'a'`` or ``'b'``."""
        kernel = self.recon_kernel
        return [t.left for t in kernel] if leg == "a" else [t.right for t in kernel]

    def filter_leg(self, t_harm: np.ndarray, leg: str = "a", name: str = "map", cache=None) -> dict:
        """Real-space filtered maps of one leg on the working grid (one inverse FFT per factor).

        ``cache`` (a dict) lets estimators sharing factors share maps of the same field; the
        field is checked and moved to the working grid only if a factor is missing from it.
        """
        return _fill_leg_maps(self, self.leg_factors(leg), t_harm, name, cache)

    def combine(self, maps_a: dict, maps_b: dict, modes=None) -> np.ndarray:
        """Unit-response estimate on the working grid from filtered leg maps (0 beyond Lmax:
        the normalisation vanishes there); with ``modes`` (``work.compact_modes(l_cut)``)
        only those modes, as a compact vector (flat: by pruned transforms)."""
        out = self.work.combine_legs(self.recon_kernel, maps_a, maps_b, modes)
        out *= self.norm_work if modes is None else modes.take(self.norm_work)
        return out

    def reconstruct_work(self, ta: np.ndarray, tb: np.ndarray | None = None) -> np.ndarray:
        """x̂_L on the working grid (zero beyond Lmax)."""
        same = tb is None or tb is ta
        maps_a = self.filter_leg(ta, "a", "ta")
        if same and self.legs.same:
            maps_b = self.filter_leg(ta, "b", "ta", cache=maps_a)
        else:
            maps_b = self.filter_leg(ta if tb is None else tb, "b", "tb")
        return self.combine(maps_a, maps_b)

    def reconstruct(self, ta: np.ndarray, tb: np.ndarray | None = None) -> np.ndarray:
        """Unit-response estimate x̂_L from harmonic legs (input grid in, input grid out).

        ``tb=None`` uses ``ta`` for both legs.
        """
        return self.legs.to_input(self.reconstruct_work(ta, tb))

    # ----------------------------------------------------------- Gaussian N0
    def _cov_integral(self, other, spectra) -> np.ndarray:
        """∫ g^x [g^y C^{AC}C^{BD} + g^y(swap) C^{AD}C^{BC}] on the working grid."""
        lg = self.legs
        s = {k: lg.spectrum(v, f"C{k.upper()}") for k, v in spectra.items()}
        direct = kn.product(self.weight_kernel, kn.scaled(other.weight_kernel, s["ac"], s["bd"]))
        cross = kn.product(self.weight_kernel, kn.scaled(kn.swapped(other.weight_kernel), s["ad"], s["bc"]))
        return kn.integrate(self.work, direct + cross)

    def fingerprint(self) -> str:
        """Hash of everything that defines the estimate (see :class:`Estimator`)."""
        lg = self.legs
        blob = "|".join([
            self.kind, grid_token(self.geometry), grid_token(self.work),
            f"{lg.lmin:g}-{lg.lmax:g}-{lg.Lmax:g}", lg.tok_a, lg.tok_b,
            kernel_token(self.weight_kernel), kernel_token(self.coupling_kernel),
        ])
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def n0_work(self, other=None, *, cl_ac=None, cl_bd=None, cl_ad=None, cl_bc=None) -> np.ndarray:
        """Gaussian (disconnected) N0 of ⟨x̂^{AB} ŷ^{CD*}⟩ on the working grid.

        ``other`` is the CD estimator (default: this one). The four spectra are the true
        cross-spectra of the legs (ℓ-indexed 1D arrays, or 2D input-grid arrays such as a
        measured smoothed 2D power). Defaults, valid when the legs are the filters' own
        C^tot: for one estimator with identical legs all four are its C^tot; legs that
        differ need ``cl_ad``/``cl_bc`` (the A×B cross spectrum) to be given.
        """
        other = self if other is None else other
        if not isinstance(other, Estimator):
            raise TypeError(f"other must be an estimator "
                            f"(spectra are keyword-only), got {type(other).__name__}")
        if not isinstance(other, QuadraticEstimator):
            # a hardened CD estimator: ⟨x y*⟩ with the roles of AD and BC exchanged
            return other.n0_work(self, cl_ac=cl_ac, cl_bd=cl_bd, cl_ad=cl_bc, cl_bc=cl_ad)
        self._check_compatible(other)
        lg = self.legs
        if cl_ac is None:
            cl_ac = lg.cl_tot_a
        if cl_bd is None:
            cl_bd = lg.cl_tot_b
        if cl_ad is None or cl_bc is None:
            if not (lg.same and other.legs.same):
                raise ValueError(
                    "cl_ad and cl_bc (cross-spectra between different legs) must be given "
                    "when the legs differ"
                )
            cl_ad = cl_ac if cl_ad is None else cl_ad
            cl_bc = cl_ac if cl_bc is None else cl_bc
        spectra = {"ac": cl_ac, "bd": cl_bd, "ad": cl_ad, "bc": cl_bc}
        return self.norm_work * other.norm_work * self._cov_integral(other, spectra)

    def n0(self, other=None, *, cl_ac=None, cl_bd=None, cl_ad=None, cl_bc=None) -> np.ndarray:
        """Gaussian N0 on the input grid (see :meth:`n0_work`)."""
        return self.legs.to_input(
            self.n0_work(other, cl_ac=cl_ac, cl_bd=cl_bd, cl_ad=cl_ad, cl_bc=cl_bc)).real
