"""Flat-sky patch geometry and the physical Fourier convention (``docs/conventions.md``).

Convention (fixed here, used everywhere):

* ``T(l) = ∫ d²x e^{-i l·x} T(x) ≈ Δ² · FFT[T]``  with Δ² the pixel area in sr;
* ``T(x) = ∫ d²l/(2π)² e^{i l·x} T(l) ≈ IFFT[T(l)] / Δ²``;
* ``⟨T(l) T*(l')⟩ = A δ_{ll'} C_l``, so ``C_l ≈ |T(l)|² / A`` with ``A`` the patch area (sr);
* ``∫ d²l/(2π)² f(l) ≈ (1/A) Σ_l f(l)``.

Harmonic arrays live on the real-FFT half plane, shape ``(ny, nx//2 + 1)``. Maps are
``(ny, nx)`` arrays, y (declination-like) first. Angles are in arcmin at the interface.

:class:`FlatSkyGeometry` is the flat-sky implementation of the harmonic-backend protocol
:class:`ksztri_infer.harmonic.HarmonicBackend` (``docs/harmonic_backend.md``): the grids and
transforms are here, the rest of the protocol in :mod:`.backend`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..modes import smooth_integer
from ..readers import require_shape
from . import fft
from .backend import FlatHarmonicMethods
from .units import ARCMIN

__all__ = ["FlatSkyGeometry", "ARCMIN"]


def _fft_friendly(n: int) -> int:
    """Smallest even integer ≥ n whose prime factors are 2, 3, 5 and 7."""
    return smooth_integer(n, (2, 3, 5, 7), even=True)


@dataclass(frozen=True, eq=False)
class FlatSkyGeometry(FlatHarmonicMethods):
    """A rectangular flat-sky patch of ``shape = (ny, nx)`` pixels.

    Parameters
    ----------
    shape : (ny, nx)
        Pixels along y and x.
    res_arcmin : float or (res_y, res_x)
        Pixel side in arcmin (two values for rectangular pixels).
    wcs : astropy.wcs.WCS, optional
        The map's WCS when the geometry came from a FITS file (kept for writing).
    """

    shape: tuple[int, int]
    res_arcmin: float | tuple[float, float]
    wcs: object = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        shape = tuple(int(s) for s in np.atleast_1d(self.shape))
        if len(shape) != 2 or min(shape) < 2:
            raise ValueError(f"shape must be two integers >= 2, got {self.shape!r}")
        res = np.broadcast_to(np.asarray(self.res_arcmin, dtype=float), (2,))
        if not np.all(np.isfinite(res)) or np.any(res <= 0):
            raise ValueError(f"res_arcmin must be positive and finite, got {self.res_arcmin!r}")
        object.__setattr__(self, "shape", shape)
        scalar = res[0] == res[1]
        object.__setattr__(
            self, "res_arcmin", float(res[0]) if scalar else (float(res[0]), float(res[1]))
        )

    # ------------------------------------------------------------------ basics
    @property
    def res_yx(self) -> tuple[float, float]:
        """Pixel sides (dy, dx) in radians."""
        r = np.broadcast_to(np.asarray(self.res_arcmin, dtype=float), (2,))
        return float(r[0] * ARCMIN), float(r[1] * ARCMIN)

    @property
    def pixel_area(self) -> float:
        """Pixel area Δ² in sr."""
        dy, dx = self.res_yx
        return dy * dx

    @property
    def area(self) -> float:
        """Patch area A in sr."""
        return self.pixel_area * self.shape[0] * self.shape[1]

    @property
    def hshape(self) -> tuple[int, int]:
        """Shape of harmonic arrays, ``(ny, nx//2 + 1)``."""
        return (self.shape[0], self.shape[1] // 2 + 1)

    @property
    def fundamental(self) -> tuple[float, float]:
        """Fundamental modes (Δl_y, Δl_x) = 2π / side."""
        dy, dx = self.res_yx
        return 2 * np.pi / (self.shape[0] * dy), 2 * np.pi / (self.shape[1] * dx)

    @property
    def nyquist(self) -> float:
        """The smaller of the two axes' Nyquist multipoles, π / pixel side."""
        dy, dx = self.res_yx
        return float(np.pi / max(dy, dx))

    @property
    def lymap(self) -> np.ndarray:
        """l_y on the half plane, shape ``hshape``."""
        return self._lgrids[0]

    @property
    def lxmap(self) -> np.ndarray:
        """l_x on the half plane, shape ``hshape``."""
        return self._lgrids[1]

    @property
    def lmap(self) -> np.ndarray:
        """|l| on the half plane, shape ``hshape``."""
        return self._lgrids[2]

    @property
    def _lgrids(self):
        cache = self.__dict__.get("_lgrid_cache")
        if cache is None:
            dy, dx = self.res_yx
            ly = 2 * np.pi * np.fft.fftfreq(self.shape[0], dy)
            lx = 2 * np.pi * np.fft.rfftfreq(self.shape[1], dx)
            lymap, lxmap = np.meshgrid(ly, lx, indexing="ij")
            cache = (lymap, lxmap, np.hypot(lymap, lxmap))
            for a in cache:
                a.setflags(write=False)
            object.__setattr__(self, "_lgrid_cache", cache)
        return cache

    @property
    def multiplicity(self) -> np.ndarray:
        """How many full-plane modes each half-plane mode stands for (1 or 2).

        The l_x = 0 column, and the Nyquist column for even nx, stand for themselves;
        every other half-plane mode also stands for its mirror −l.
        """
        cache = self.__dict__.get("_mult_cache")
        if cache is None:
            cache = np.full(self.hshape, 2.0)
            cache[:, 0] = 1.0
            if self.shape[1] % 2 == 0:
                cache[:, -1] = 1.0
            cache.setflags(write=False)
            object.__setattr__(self, "_mult_cache", cache)
        return cache

    # -------------------------------------------------------------- transforms
    def map2harm(self, m: np.ndarray, check: bool = True) -> np.ndarray:
        """T(l) = Δ² FFT[T(x)] on the half plane (units: map units × sr).

        ``check=False`` skips the shape and finiteness check (one pass over the map), for
        maps the package built itself from checked inputs (simulation loops).
        """
        if check:
            m = self.check_map(m, "map")
        return fft.rfft2(m, scale=self.pixel_area)

    def harm2map(self, h: np.ndarray, check: bool = True, overwrite: bool = False) -> np.ndarray:
        """T(x) = IFFT[T(l)] / Δ²; inverse of :meth:`map2harm` (``check`` as there;
        ``overwrite``: ``h`` is a temporary the transform may destroy, saving a copy)."""
        if check:
            h = self.check_harm(h, "harmonic field")
        return fft.irfft2(h, self.shape, scale=1.0 / self.pixel_area, overwrite_input=overwrite)

    # --------------------------------------------------------------- checking
    def check_map(self, m, name: str = "map") -> np.ndarray:
        """Return ``m`` as a float array of this geometry's shape, or raise ValueError."""
        return require_shape(m, self.shape, name)

    def check_harm(self, h, name: str = "harmonic field") -> np.ndarray:
        """Return ``h`` if it is a finite half-plane array of this geometry, else raise."""
        return require_shape(h, self.hshape, name)

    # ------------------------------------------------------------ conveniences
    def power(self, ha: np.ndarray, hb: np.ndarray | None = None) -> np.ndarray:
        """2D (cross-)power Re[a b*] / A on the half plane."""
        hb = ha if hb is None else hb
        return (ha * np.conj(hb)).real / self.area

    def integrate(self, f: np.ndarray) -> float:
        """∫ d²l/(2π)² f(l) over the full plane, for f even in l given on the half plane."""
        return float(np.sum(self.multiplicity * f) / self.area)

    def convolve(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """∫ d²l/(2π)² a(l) b(L−l) = FT[a(x) b(x)](L), for Hermitian a, b (3 transforms)."""
        return self.map2harm(self.harm2map(a) * self.harm2map(b))

    def resampled(self, lmax_needed: float) -> FlatSkyGeometry:
        """The same patch on the smallest FFT-friendly grid whose Nyquist ≥ ``lmax_needed``.

        Keeps the patch size (so the same fundamental modes and the same mode lattice).
        An axis is only enlarged when its Nyquist is below ``lmax_needed``; returns
        ``self`` when nothing changes.
        """
        new = []
        for n, dl, d in zip(self.shape, self.fundamental, self.res_yx):
            m = _fft_friendly(2 * lmax_needed / dl + 2)
            new.append(m if (m < n or np.pi / d < lmax_needed) else n)
        if tuple(new) == self.shape:
            return self
        dy, dx = self.res_yx
        res = (dy * self.shape[0] / new[0] / ARCMIN, dx * self.shape[1] / new[1] / ARCMIN)
        return FlatSkyGeometry(tuple(new), res)

    def transfer_harm(self, h: np.ndarray, target: FlatSkyGeometry) -> np.ndarray:
        """Copy the modes of ``h`` (on this grid) onto ``target``, a grid of the same patch.

        Modes both grids hold are copied; the others are zero. Per axis, the frequencies
        kept are those with |k| < m/2 for m the smaller of the two sizes (an even
        smaller axis loses its Nyquist row/column, which has no unique partner).
        """
        if target.shape == self.shape:
            return h
        h = np.asarray(h)
        if h.shape != self.hshape:
            raise ValueError(f"harmonic field has shape {h.shape}, expected {self.hshape}")
        out = np.zeros(target.hshape, dtype=h.dtype)
        (ns, nxs), (nt, nxt) = self.shape, target.shape
        m = min(ns, nt)
        if ns == nt:
            rows = [(slice(None), slice(None))]
        else:
            p = (m - 1) // 2 + 1
            q = (m - 1) // 2
            rows = [(slice(0, p), slice(0, p))]
            if q:
                rows.append((slice(ns - q, ns), slice(nt - q, nt)))
        if nxs == nxt:
            cs = ct = slice(None)
        else:
            px = (min(nxs, nxt) - 1) // 2 + 1
            cs = ct = slice(0, px)
        for rsrc, rdst in rows:
            out[rdst, ct] = h[rsrc, cs]
        return out

    # -------------------------------------------------------------- FITS / WCS
    @classmethod
    def from_fits(cls, path, hdu: int = 0) -> FlatSkyGeometry:
        """Geometry of a 2D CAR or tangent-plane (TAN) FITS map, read with astropy.

        For CAR the x pixel side is ``|CDELT1| cos(dec_centre)`` (flat-sky approximation at
        the patch centre); for TAN the projection-plane pixel scales are used. Only the
        header is read; a missing, truncated or damaged file, or a header without a usable
        2D geometry, is one :class:`~ksztri_infer.readers.InputError` naming the file
        (:func:`~ksztri_infer.flatsky.io.read_geometry`, ``docs/conventions.md``, "Bad input").
        """
        from .io import read_geometry

        return read_geometry(path, hdu, "FITS file")

    @classmethod
    def from_header(cls, header) -> FlatSkyGeometry:
        """Geometry from a FITS header (see :meth:`from_fits`)."""
        from astropy.wcs import WCS

        if header.get("NAXIS", 0) < 2:
            raise ValueError("FITS header describes fewer than 2 axes; expected a 2D map")
        wcs = WCS(header, naxis=2)
        ctype = [str(c).upper() for c in wcs.wcs.ctype]
        proj = {c[-3:] for c in ctype}
        shape = (int(header["NAXIS2"]), int(header["NAXIS1"]))
        if proj == {"CAR"}:
            cdelt = np.abs(wcs.wcs.get_cdelt()) * 60.0
            _, dec_c = wcs.wcs_pix2world([[shape[1] / 2 - 0.5, shape[0] / 2 - 0.5]], 0)[0]
            res = (float(cdelt[1]), float(cdelt[0] * np.cos(np.deg2rad(dec_c))))
        elif proj == {"TAN"}:
            from astropy.wcs.utils import proj_plane_pixel_scales

            scales = proj_plane_pixel_scales(wcs) * 60.0  # deg -> arcmin, (x, y)
            res = (float(scales[1]), float(scales[0]))
        else:
            raise ValueError(f"unsupported FITS projection {ctype}; expected CAR or TAN")
        return cls(shape, res, wcs=wcs)

    def make_wcs(self, ra0_deg: float = 0.0, dec0_deg: float = 0.0):
        """A CAR WCS centred on (ra0, dec0) with this geometry's pixels (or the stored one)."""
        if self.wcs is not None:
            return self.wcs
        from astropy.wcs import WCS

        ry, rx = np.broadcast_to(np.asarray(self.res_arcmin, dtype=float), (2,))
        w = WCS(naxis=2)
        w.wcs.ctype = ["RA---CAR", "DEC--CAR"]
        w.wcs.cunit = ["deg", "deg"]
        w.wcs.cdelt = [-rx / 60.0, ry / 60.0]
        w.wcs.crval = [ra0_deg, dec0_deg]
        w.wcs.crpix = [self.shape[1] / 2 + 0.5, self.shape[0] / 2 + 0.5]
        return w
