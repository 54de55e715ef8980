"""Primary CMB: shipped CAMB spectra and lensed Gaussian realisations.

Spectra (``cmb_spectra()``) are ℓ-indexed raw C_ℓ arrays (ℓ = 0 … 20000), made by
``scripts/make_cmb_spectra.py`` with CAMB for Planck-2018 ΛCDM: TT in μK_CMB², C_L^φφ
dimensionless. Beyond the last multipole they are taken as zero.

Lensing (``lensed_cmb``): an unlensed Gaussian T̃ and a Gaussian potential φ are drawn on
the grid; T(x) = T̃(x + ∇φ(x)). T̃ is Fourier-interpolated onto a grid ``upsample`` times
finer (exact for a band-limited field), then evaluated at the displaced positions with a
periodic B-spline of order ``order`` (scipy ``map_coordinates``, ``mode='grid-wrap'``).
Flat-sky: the deflection is α = ∇φ in radians on the tangent plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np
from scipy import ndimage

from ..flatsky import FlatSkyGeometry
from ..readers import load_npz
from .random import gaussian_harm

__all__ = ["CMBSpectra", "cmb_spectra", "lensed_cmb", "lens_map", "deflection_field"]

_DATA_FILE = "cmb_spectra_planck2018.npz"


@dataclass(frozen=True)
class CMBSpectra:
    """ℓ-indexed CMB spectra (raw C_ℓ): TT in μK_CMB², ``pp`` = C_L^φφ (dimensionless)."""

    tt_unlensed: np.ndarray
    tt_lensed: np.ndarray
    tt_grad: np.ndarray
    pp: np.ndarray
    params: str = ""
    camb_version: str = ""

    KEYS = ("tt_unlensed", "tt_lensed", "tt_grad", "pp")

    @property
    def lmax(self) -> int:
        return self.tt_lensed.size - 1

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self.KEYS:
            raise KeyError(f"{key!r}; available: {', '.join(self.KEYS)}")
        return getattr(self, key)

    def keys(self):
        return self.KEYS


@lru_cache(maxsize=2)
def _load(path: str | None) -> CMBSpectra:
    if path is None:
        ref = resources.files("ksztri_infer.sky").joinpath("data", _DATA_FILE)
        with resources.as_file(ref) as p, np.load(p, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    else:
        data = load_npz(path, "CMB spectra file", keys=CMBSpectra.KEYS)
    arrays = {}
    for k in CMBSpectra.KEYS:
        if k not in data:
            raise ValueError(f"CMB spectra file lacks array {k!r}")
        a = np.asarray(data[k], dtype=np.float64)
        if a.ndim != 1 or a.size < 2 or not np.all(np.isfinite(a)):
            raise ValueError(f"CMB spectra file {path}: {k} must be a finite 1D ℓ-indexed array, "
                             f"got shape {a.shape}")
        a.setflags(write=False)
        arrays[k] = a
    return CMBSpectra(**arrays, params=str(data.get("params", "")),
                      camb_version=str(data.get("camb_version", "")))


def cmb_spectra(path=None) -> CMBSpectra:
    """The shipped Planck-2018 CAMB spectra (or those in an npz file written by the script).

    Keys/attributes ``tt_unlensed``, ``tt_lensed``, ``tt_grad`` (μK²) and ``pp`` (C_L^φφ).
    Arrays are read-only; copy before modifying.
    """
    return _load(None if path is None else str(path))


def deflection_field(geometry: FlatSkyGeometry, phi_harm: np.ndarray):
    """Deflection α = ∇φ (radians) as two maps (α_y, α_x) from the harmonic φ(l)."""
    ay = geometry.harm2map(1j * geometry.lymap * phi_harm)
    ax = geometry.harm2map(1j * geometry.lxmap * phi_harm)
    return ay, ax


def lens_map(geometry: FlatSkyGeometry, t_harm: np.ndarray, phi_harm: np.ndarray,
             upsample: int = 2, order: int = 3) -> np.ndarray:
    """Remap T̃ by the deflection ∇φ: returns the lensed map T(x) = T̃(x + ∇φ(x)).

    ``t_harm``, ``phi_harm``: harmonic unlensed temperature and potential on the half plane
    of ``geometry``. The field is taken as periodic on the patch.
    """
    if int(upsample) != upsample or upsample < 1:
        raise ValueError(f"upsample must be a positive integer, got {upsample!r}")
    if order not in (1, 3, 4, 5):
        raise ValueError(f"order must be 1, 3, 4 or 5 (spline order), got {order!r}")
    upsample = int(upsample)
    geometry.check_harm(t_harm, "t_harm")
    geometry.check_harm(phi_harm, "phi_harm")
    ay, ax = deflection_field(geometry, phi_harm)
    dy, dx = geometry.res_yx
    ny, nx = geometry.shape
    # positions in units of the fine grid's pixels
    iy = (np.arange(ny, dtype=float)[:, None] + ay / dy) * upsample
    ix = (np.arange(nx, dtype=float)[None, :] + ax / dx) * upsample
    del ay, ax
    if upsample == 1:
        fine = geometry.harm2map(t_harm)
    else:
        res = np.broadcast_to(np.asarray(geometry.res_arcmin, float), (2,)) / upsample
        fine_geom = FlatSkyGeometry((ny * upsample, nx * upsample), tuple(res))
        h = geometry.transfer_harm(t_harm, fine_geom)  # same patch: zero-padded modes
        fine = _irfft_scipy(h, fine_geom)
        del h
    coeffs = ndimage.spline_filter(fine, order=order, mode="grid-wrap") if order > 1 else fine
    del fine
    out = ndimage.map_coordinates(coeffs, [iy, ix], order=order, mode="grid-wrap",
                                  prefilter=False)
    return out


def _irfft_scipy(h: np.ndarray, geometry: FlatSkyGeometry) -> np.ndarray:
    """harm2map on a grid used only once (no FFTW plan): scipy.fft with all workers."""
    import scipy.fft

    from ..flatsky.fft import n_threads

    return scipy.fft.irfft2(h, s=geometry.shape, workers=n_threads()) / geometry.pixel_area


def lensed_cmb(geometry: FlatSkyGeometry, rng_unlensed: np.random.Generator,
               rng_phi: np.random.Generator, spectra: CMBSpectra | None = None,
               lensed: bool = True, upsample: int = 2, order: int = 3,
               return_phi: bool = False):
    """A (lensed) CMB temperature realisation; returns its harmonic field (μK · sr).

    With ``return_phi`` also the harmonic φ(l) used. ``lensed=False`` returns T̃.
    """
    spectra = cmb_spectra() if spectra is None else spectra
    t_harm = gaussian_harm(geometry, spectra.tt_unlensed, rng_unlensed, "tt_unlensed")
    if not lensed:
        return (t_harm, None) if return_phi else t_harm
    phi_harm = gaussian_harm(geometry, spectra.pp, rng_phi, "pp")
    tmap = lens_map(geometry, t_harm, phi_harm, upsample=upsample, order=order)
    out = geometry.map2harm(tmap)
    return (out, phi_harm) if return_phi else out
