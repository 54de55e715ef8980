"""Flat-sky (multi-frequency) matched filters, S/N maps, peak finding and sub-pixel peaks.

Conventions (``docs/conventions.md``, ``docs/preprocess.md`` "Matched filter")
------------------------------------------------------------------------------
* Harmonic fields are ``T(l) = Δ² FFT[T(x)]`` on the half plane, maps in μK_CMB.
* An object of amplitude ``A`` at position ``x₀`` adds ``m_ν(l) = A F_ν(l) e^{−i l·x₀}``
  to channel ν, with ``F_ν(l)`` the *template*: profile × beam × SED (μK_CMB·sr per unit
  amplitude). For a point source of flux S (Jy) at ν, ``F = B_ℓ · u_ν`` with ``u_ν`` the
  μK_CMB per Jy/sr of the channel, so ``A = S`` in Jy; for a tSZ cluster
  ``F_ν = T_CMB f(ν) u(ℓθ₅₀₀) B_ν,ℓ`` and ``A = Y`` in sr.
* With the noise-plus-background cross power ``N_νν'(l)`` (μK² sr) the matched filter is

      Ψ_ν(l) = σ² Σ_ν' [N⁻¹(l)]_νν' F_ν'(l),     σ⁻² = ∫ d²l/(2π)² F^T N⁻¹ F,

  and the filtered map ``A(x) = ∫ d²l/(2π)² Σ_ν Ψ_ν(l) m_ν(l) e^{i l·x}`` is an unbiased
  amplitude at the object's position with noise variance ``σ² = ∫ d²l/(2π)² Ψ^T N Ψ``
  (Herranz et al. 2002; Melin, Bartlett & Delabrouille 2006). For one channel this is
  ``ψ ∝ F / N``.
* Positions are pixel coordinates (row ``iy``, column ``ix``; the FFT places pixel ``i``
  at ``i × res``). Catalogues convert them to arcmin from the map corner with pixel
  centres at ``(i + ½) × res`` (the convention of :func:`ksztri_infer.flatsky.patch_mask`
  and of the simulator).

Everything is FFT based; peak refinement and amplitude fits evaluate the band-limited
filtered field at sub-pixel positions from its exact synthesis on a 1.5× finer grid with
a windowed-sinc interpolation (:class:`FieldEvaluator`; the exact separable Fourier sums
remain available and are used for a few points).

The concepts live in their own modules, re-exported here: :mod:`.noise_power` (the
noise-plus-background power), this module (the filter, N⁻¹ and point-like objects'
harmonics), :mod:`.field_eval` (sub-pixel field values) and :mod:`.peaks` (S/N maps,
peaks, amplitude fits). The harmonic side uses the geometry through the harmonic-backend
protocol (``docs/harmonic_backend.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..flatsky import FlatSkyGeometry
from .field_eval import FieldEvaluator
from .noise_power import binned_power, measure_noise_power, smooth_power_ell, smooth_power_grid
from .peaks import disc_footprint, find_peaks, fit_amplitudes, local_rms

__all__ = [
    "binned_power",
    "smooth_power_ell",
    "smooth_power_grid",
    "measure_noise_power",
    "MatchedFilter",
    "inverse_noise",
    "FieldEvaluator",
    "find_peaks",
    "local_rms",
    "fit_amplitudes",
    "delta_harm",
    "disc_footprint",
]


# --------------------------------------------------------------- matched filter
@dataclass(eq=False)
class MatchedFilter:
    """Matched filter of templates ``F`` (n, *hshape) against noise ``N`` (n, n, *hshape).

    ``kept`` (bool half-plane array) selects the modes used (ℓ range, Fourier mask). After
    construction: ``psi`` (n, *hshape), ``sigma`` (amplitude units) and ``kernel_harm``
    = Ψ^T F (the filtered response to a unit object at the origin, 1 at zero lag).
    ``regularisation``: relative ridge added to the diagonal of N before inversion;
    ``noise_inv``: N⁻¹ from :func:`inverse_noise` (shared by a family of templates).
    """

    geometry: FlatSkyGeometry
    templates: np.ndarray
    noise: np.ndarray
    kept: np.ndarray
    regularisation: float = 1e-8
    noise_inv: np.ndarray | None = None

    def __post_init__(self):
        g = self.geometry
        f = np.asarray(self.templates, dtype=float)
        if f.ndim == 2:
            f = f[None]
        n = f.shape[0]
        nn = np.asarray(self.noise, dtype=float)
        if nn.ndim == 2:
            nn = nn[None, None]
        if f.shape[1:] != g.hshape or nn.shape != (n, n) + g.hshape:
            raise ValueError(f"templates {f.shape} / noise {nn.shape} do not fit {n} channel(s) "
                             f"on the half plane {g.hshape}")
        kept, ninv_f, self.noise_inv = noise_weighted(f, nn, self.kept, self.regularisation, self.noise_inv)
        self.sigma, self.psi = filter_weights(f, ninv_f, g.integrate(np.sum(f * ninv_f, axis=0)), "modes")
        self.kernel_harm = np.sum(self.psi * f, axis=0)
        self.kept = kept
        self.templates = f
        self.noise = nn

    @property
    def kernel_map(self) -> np.ndarray:
        """The filtered unit response on the grid (cached; one inverse FFT)."""
        k = self.__dict__.get("_kernel_map")
        if k is None:
            k = self.geometry.harm2map(self.kernel_harm.astype(complex))
            self._kernel_map = k
        return k

    @property
    def kernel_evaluator(self) -> FieldEvaluator:
        """:class:`FieldEvaluator` of the unit response (cached with its fine grid)."""
        ev = self.__dict__.get("_kernel_ev")
        if ev is None:
            ev = self._kernel_ev = FieldEvaluator(self.geometry, self.kernel_harm.astype(complex))
        return ev

    def filter_harm(self, harms) -> np.ndarray:
        """Σ_ν Ψ_ν m_ν (half plane): the harmonic filtered field (amplitude · sr)."""
        out = np.zeros(self.geometry.hshape, complex)
        for p, h in zip(self.psi, harms):
            out += p * h
        return out

    def filtered_map(self, harms) -> np.ndarray:
        """Filtered map A(x) in amplitude units (Jy for sources, sr of Y for clusters)."""
        return self.geometry.harm2map(self.filter_harm(harms))


def noise_weighted(f: np.ndarray, nn: np.ndarray, kept, regularisation: float, noise_inv=None):
    """``(kept, N⁻¹F, N⁻¹)`` of templates ``f`` (n, …) against noise ``nn`` (n, n, …) on any
    mode array (the flat half plane or the sphere's ℓ): the modes ``kept`` where every
    channel's noise is positive; one channel divides, several invert N per mode
    (:func:`inverse_noise`, or the given ``noise_inv``; None is returned for one channel)."""
    diag = np.einsum("ii...->i...", nn)
    kept = np.asarray(kept, bool) & np.all(diag > 0, axis=0)
    if f.shape[0] == 1:
        return kept, np.where(kept, f[0] / np.where(kept, diag[0], 1.0), 0.0)[None], noise_inv
    if noise_inv is None:
        noise_inv = inverse_noise(nn, kept, regularisation)
    return kept, np.einsum("ij...,j...->i...", noise_inv, f), noise_inv


def filter_weights(f: np.ndarray, ninv_f: np.ndarray, inv_var: float, modes: str) -> tuple:
    """``(σ, ψ)`` of the matched filter from its inverse variance FᵀN⁻¹F integrated over the
    modes (``modes`` names them in the error): σ = (FᵀN⁻¹F)^−½, ψ = σ² N⁻¹F."""
    if not np.isfinite(inv_var) or inv_var <= 0:
        raise ValueError("matched filter has no signal-to-noise: the template vanishes on the "
                         f"{modes} kept (check the ℓ range, beam and SED)")
    sigma = float(1.0 / np.sqrt(inv_var))
    return sigma, ninv_f * sigma**2


def inverse_noise(noise: np.ndarray, kept: np.ndarray, regularisation: float = 1e-8):
    """Per-mode inverse of the (n, n, *hshape) noise matrices on ``kept`` modes (0 elsewhere).

    Each matrix is scaled to unit diagonal and given a ridge ``regularisation`` before the
    inversion (a stated regularisation for near-singular channel covariances). Modes with a
    non-positive auto power (smoothing can undershoot where the power falls steeply) are
    treated as not kept.
    """
    n = noise.shape[0]
    # modes where a smoothed auto power is not positive carry no usable information
    kept = np.asarray(kept, bool) & np.all(np.einsum("ii...->i...", noise) > 0, axis=0)
    mat = np.moveaxis(noise[:, :, kept], -1, 0)  # (m, n, n)
    scale = np.sqrt(np.einsum("mii->mi", mat))
    mat = mat / scale[:, :, None] / scale[:, None, :] + regularisation * np.eye(n)
    inv = np.linalg.inv(mat) / scale[:, :, None] / scale[:, None, :]
    out = np.zeros(noise.shape)
    out[:, :, kept] = np.moveaxis(inv, 0, -1)
    return out


def delta_harm(geometry: FlatSkyGeometry, iy, ix, amplitude) -> np.ndarray:
    """Σ_s A_s e^{−i l·x_s} on the half plane for sub-pixel positions (pixel units).

    Exact band-limited deltas (no pixel window); cost O(n_src · (ny + nx/2) + ny·nx/2·n_src)
    as one matrix product.
    """
    iy, ix, a = (np.atleast_1d(np.asarray(v, float)) for v in (iy, ix, amplitude))
    if iy.size == 0:
        return np.zeros(geometry.hshape, complex)
    dy, dx = geometry.res_yx
    ly = geometry.lymap[:, 0]
    lx = geometry.lxmap[0]
    ey = np.exp(-1j * np.outer(ly, iy * dy)) * a  # (ny, ns)
    ex = np.exp(-1j * np.outer(ix * dx, lx))  # (ns, nkx)
    return ey @ ex
