"""Survey inputs on the sphere: the CAR pixel window, HEALPix (Planck) maps reprojected to
CAR, and a Galactic mask rotated to equatorial and apodized.

Method and tests: ``docs/sphere.md``, "Survey inputs on the sphere".

* **Pixel window** (decision): a CAR map made by a map-maker holds pixel averages, the
  sky convolved with the pixel's top-hat in (RA, dec); in the Fourier space of the pixel
  grid that is the separable window W(k_y, k_x) = sinc(k_y) sinc(k_x) (k in cycles per
  pixel, ``np.sinc``), exact along the rings (a top-hat in RA multiplies the mode m by
  sinc(m Δα/2π)) and, in dec, for the rows' coordinate. It is **deconvolved from the data
  maps when they are read** (as pixell ``enmap.apply_window(m, pow=-1)``, what ACT does),
  not put into the beams: the window is not isotropic (a function of m and of the row
  frequency, not of ℓ alone), and the simulated maps of this package are point samples of
  band-limited fields (the backend's ``harm2map``) without a window, so deconvolving the
  data makes data and simulations agree.
* **HEALPix → CAR**: alms by healpy (``niter`` Jacobi iterations) to min(lmax, 3 nside − 1)
  (HEALPix's quadrature: ~1e-6 in C_ℓ to ℓ ≈ 2 nside, ~0.3% close to 3 nside),
  the HEALPix pixel window divided out (when given: healpy's tables are a download, not
  part of healpy; without them fold the window into the channel's beam file), rotated
  Galactic → equatorial (ICRS; healpy's ``Rotator(coord=["G", "C"])``) and synthesised on
  the CAR geometry; a scale factor (units: the caller's) multiplies the map.
* **Galactic mask**: the CAR pixel centres' Galactic coordinates (astropy, ICRS →
  Galactic) looked up in the HEALPix mask (nearest pixel; a binary mask thresholded at
  0.5), then a cosine taper w(d) = ½ (1 − cos(π d / r)) for d < r, 1 beyond, of the
  great-circle distance d to the nearest masked pixel centre (pixell
  ``enmap.distance_transform``), r the apodization width.
"""

from __future__ import annotations

import numpy as np

from .healpix import _nside, healpix_alm

__all__ = ["pixel_window_1d", "deconvolve_pixel_window", "healpix_map_to_car", "galactic_lookup",
           "cosine_apodize", "galactic_mask_car"]

#: rows converted to Galactic coordinates at a time (bounds the memory of astropy's transform)
_ROW_BLOCK = 256


def pixel_window_1d(n: int) -> np.ndarray:
    """The window of n pixels along one axis at the FFT frequencies: sinc(k), k =
    ``np.fft.fftfreq(n)`` in cycles per pixel (pixell's ``calc_window`` of order 0)."""
    return np.sinc(np.fft.fftfreq(int(n)))


def deconvolve_pixel_window(m: np.ndarray, power: float = -1.0) -> np.ndarray:
    """``m`` with the separable CAR pixel window applied to ``power`` (−1: deconvolved): a 2D
    FFT of the map's pixels times W_y^power W_x^power (:func:`pixel_window_1d`), what pixell
    ``enmap.apply_window(m, pow=power)`` does; a new float64 array."""
    m = np.asarray(m, dtype=np.float64)
    wy, wx = pixel_window_1d(m.shape[-2]), pixel_window_1d(m.shape[-1])
    f = np.fft.fft2(m) * (wy[:, None] ** float(power) * wx[None, :] ** float(power))
    return np.ascontiguousarray(np.fft.ifft2(f).real)


def healpix_map_to_car(m: np.ndarray, geometry, rot: str | None = "gal,equ", niter: int = 3,
                       pixwin=None, scale: float = 1.0) -> np.ndarray:
    """A RING HEALPix map ``m`` times ``scale`` on the CAR ``geometry`` (module doc): alms to
    min(``geometry.lmax``, 3 nside − 1), divided by ``pixwin`` (the ℓ-indexed HEALPix pixel
    window, e.g. ``healpy.pixwin(nside)``; None: not divided), rotated by ``rot``
    (``"gal,equ"``, or None), synthesised by the backend."""
    import healpy

    m = np.asarray(m, dtype=np.float64)
    nside = _nside(m.size)
    lmax = int(geometry.lmax)
    lcut = min(lmax, 3 * nside - 1)
    alm = healpix_alm(m * float(scale), lcut, niter)
    if pixwin is not None:
        pw = np.asarray(pixwin, dtype=np.float64)
        if pw.size < lcut + 1 or not np.all(pw[: lcut + 1] > 0):
            raise ValueError(f"the pixel window must be > 0 at ℓ ≤ {lcut}, got {pw.size} values")
        alm = healpy.almxfl(alm, 1.0 / pw[: lcut + 1])
    if rot is not None:
        coords = [{"gal": "G", "equ": "C", "ecl": "E"}[c.strip()] for c in rot.split(",")]
        alm = healpy.Rotator(coord=coords).rotate_alm(alm)
    if lcut != lmax:  # the alms above lcut are 0: synthesise with band-limit lcut
        geometry = type(geometry)(geometry.shape, geometry.wcs, lcut)
    return np.asarray(geometry.harm2map(alm))


def galactic_lookup(hpmask: np.ndarray, geometry) -> np.ndarray:
    """The HEALPix map ``hpmask`` (RING, Galactic coordinates) at the CAR pixel centres of
    ``geometry`` (equatorial ICRS): the value of the HEALPix pixel holding each centre."""
    import healpy
    from astropy import units as u
    from astropy.coordinates import SkyCoord

    hpmask = np.asarray(hpmask, dtype=np.float64)
    nside = _nside(hpmask.size)
    dec, ra = geometry.dec_ra()
    out = np.empty(geometry.shape)
    for y0 in range(0, dec.size, _ROW_BLOCK):
        d = dec[y0:y0 + _ROW_BLOCK]
        dd, rr = np.meshgrid(d, ra, indexing="ij")
        gal = SkyCoord(ra=rr.ravel() * u.deg, dec=dd.ravel() * u.deg, frame="icrs").galactic
        pix = healpy.ang2pix(nside, gal.l.deg, gal.b.deg, lonlat=True)
        out[y0:y0 + d.size] = hpmask[pix].reshape(dd.shape)
    return out


def cosine_apodize(binary: np.ndarray, geometry, width_deg: float) -> np.ndarray:
    """The cosine taper of a binary footprint (module doc): 0 outside, ½(1 − cos(π d/r))
    at great-circle distance d < r = ``width_deg`` from the nearest pixel outside (pixell
    ``enmap.distance_transform`` on the CAR pixel centres), 1 beyond. ``width_deg`` = 0:
    the binary mask as floats."""
    from pixell import enmap

    binary = np.asarray(binary, dtype=bool)
    if width_deg <= 0:
        return binary.astype(np.float64)
    if binary.all():
        return np.ones(binary.shape)
    r = np.deg2rad(float(width_deg))
    dist = np.asarray(enmap.distance_transform(enmap.ndmap(binary, geometry.wcs), rmax=2 * r))
    return np.where(binary, np.where(dist < r, 0.5 * (1.0 - np.cos(np.pi * dist / r)), 1.0), 0.0)


def galactic_mask_car(hpmask: np.ndarray, geometry, apod_deg: float = 3.0,
                      threshold: float = 0.5) -> np.ndarray:
    """A HEALPix Galactic-coordinate mask (1 = kept, e.g. Planck's GAL060) as an apodized
    equatorial CAR mask on ``geometry``: pixel lookup (:func:`galactic_lookup`) thresholded
    at ``threshold``, then :func:`cosine_apodize` of width ``apod_deg`` degrees."""
    return cosine_apodize(galactic_lookup(hpmask, geometry) > threshold, geometry, apod_deg)
