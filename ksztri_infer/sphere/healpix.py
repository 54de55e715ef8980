"""Reading HEALPix maps onto the curved-sky backend (``docs/sphere.md``, "HEALPix input").

The package works on CAR maps; a HEALPix map (Planck, a Galactic mask) is read here and
brought to a CAR geometry through its alms: ``a_ℓm`` by healpy's ``map2alm`` with
``niter`` Jacobi iterations (the HEALPix quadrature is not exact; three iterations bring a
band-limited map to ~1e-6 at ℓ ≤ 2 nside), then the CAR synthesis of the backend
(optionally rotated, e.g. ``rot="gal,equ"`` for a Galactic mask on an equatorial map).
Units are kept: μK_CMB maps stay μK_CMB; a mask stays a number in [0, 1] up to the ringing
of its band limit (clip it after use). Every failure to read is one
:class:`~ksztri_infer.readers.InputError` naming the file.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..readers import InputError

__all__ = ["read_healpix_map", "healpix_alm", "healpix_to_car"]


def _nside(npix: int) -> int:
    nside = int(round(np.sqrt(npix / 12.0)))
    if 12 * nside * nside != npix or nside & (nside - 1):
        raise ValueError(f"{npix} pixels is not a HEALPix map (12 nside², nside a power of 2)")
    return nside


def read_healpix_map(path, field: int = 0, what: str = "HEALPix map") -> tuple[np.ndarray, int]:
    """``(map in RING ordering, nside)`` of column ``field`` of a HEALPix FITS file.

    NESTED files are reordered to RING; UNSEEN pixels (healpy's −1.6375e30) become 0 and
    are counted in the error message if the map is otherwise not finite.
    """
    import healpy

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path} does not exist")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = healpy.read_map(str(path), field=field, nest=False, dtype=np.float64)
    except Exception as exc:  # healpy/astropy raise OSError, ValueError, TypeError, IndexError
        reason = f"{type(exc).__name__}: {exc}"
        raise InputError(f"{what} {path} is not a readable HEALPix map ({reason})") from exc
    m = np.asarray(m, dtype=np.float64)
    try:
        nside = _nside(m.size)
    except ValueError as exc:
        raise InputError(f"{what} {path}: {exc}") from exc
    m = np.where(m == healpy.UNSEEN, 0.0, m)
    if not np.all(np.isfinite(m)):
        raise InputError(f"{what} {path}: {np.sum(~np.isfinite(m))} pixels are NaN or inf")
    return m, nside


def healpix_alm(m: np.ndarray, lmax: int, niter: int = 3) -> np.ndarray:
    """Alms (healpy ordering, band-limit ``lmax``) of a RING-ordered HEALPix map."""
    import healpy

    m = np.asarray(m, dtype=np.float64)
    _nside(m.size)
    return healpy.map2alm(m, lmax=int(lmax), iter=int(niter), use_weights=False)


def healpix_to_car(m: np.ndarray, geometry, rot: str | None = None, niter: int = 3) -> np.ndarray:
    """A HEALPix map on the CAR ``geometry`` (a :class:`~.geometry.CarGeometry`): its alms
    to ``geometry.lmax`` (rotated by ``rot``, ``"gal,equ"`` say), synthesised by the backend."""
    if rot is not None:
        from pixell import reproject

        _nside(np.asarray(m).size)
        out = reproject.healpix2map(np.asarray(m, dtype=np.float64), geometry.shape, geometry.wcs,
                                    lmax=geometry.lmax, rot=rot, spin=[0], method="harm", niter=niter)
        return np.asarray(out)
    return np.asarray(geometry.harm2map(healpix_alm(m, geometry.lmax, niter)))
