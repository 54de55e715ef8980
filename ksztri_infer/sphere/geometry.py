"""The curved-sky geometry :class:`CarGeometry`: a pixell CAR map and its alms.

See ``docs/sphere.md``, "Backend (CarGeometry)". Implements
:class:`ksztri_infer.harmonic.HarmonicBackend` (``docs/harmonic_backend.md``):

* maps are pixell ``enmap.ndmap`` float64 arrays ``(ny, nx)`` of a CAR geometry, μK; every
  footprint is a slice of the full-sky Fejer-1 grid (:mod:`.footprint`);
* harmonic arrays are complex128 alms in healpy ordering for band-limit ``lmax`` (the
  ``nyquist``), ``a_ℓm = ∫ Y*_ℓm T dΩ``, shape ``hshape = (nalm,)`` (:mod:`.alm`);
* per-mode power ``Re[a b*]`` (``area`` = 1 per mode), multiplicity 1 (m = 0) or 2;
* transforms are ``pixell.curvedsky`` (ducc0) with ``KSZTRI_SHT_THREADS`` threads. On the
  full sky ``map2harm`` is pixell's "2d" transform (ducc0 ``analysis_2d``), the exact
  inverse of ``harm2map`` for maps band-limited to lmax ≤ N − 1 (N rows); with
  ``quadrature=True`` it is the projection ``Σ_i w_i Y*_ℓm(n̂_i) T_i`` with the exact
  Fejer-1 ring weights w_i (pixell "cyl"), exact for integrands of degree < N — the two
  differ for maps with power beyond lmax (2d treats the map as band-limited to lmax).
  On a band footprint it is always the pixel-area-weighted sum ``Σ_i a_i Y*_ℓm(n̂_i) T_i``
  (the sky outside counts as zero).

The rest of the protocol is :class:`~.backend.SphereHarmonicMethods`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..modes import smooth_integer
from ..readers import require_shape
from . import alm as almlib
from . import footprint as fp
from .backend import SphereHarmonicMethods, on_alms
from .lowm import lowm_map2alm, use_lowm
from .quadrature import sht_threads
from .ringsht import ring_adjoint, ring_synthesis, whole_rings

__all__ = ["CarGeometry", "friendly_rows"]


def friendly_rows(n: float) -> int:
    """Smallest integer ≥ n whose prime factors are 2, 3 and 5 (fast ring FFTs of 2n points)."""
    return smooth_integer(n, (2, 3, 5), tol=1e-9)


@dataclass(frozen=True, eq=False)
class CarGeometry(SphereHarmonicMethods):
    """A CAR map geometry (``shape``, astropy ``wcs``) with alms of band-limit ``lmax``.

    ``lmax`` defaults to the largest band-limit the grid transforms exactly, N − 1 for
    N = 180°/Δδ rows of the full sky (ducc0's Fejer-1 limit; ``nyquist`` = ``lmax``).
    ``out_lmax`` is set on the grids of :meth:`estimator_grid`: the band-limit of
    ``combine_legs``' and ``kernel_integral``'s outputs (None: ``lmax``).
    """

    shape: tuple
    wcs: object
    lmax: int | None = None
    out_lmax: int | None = None

    def __post_init__(self):
        shape = tuple(int(s) for s in self.shape)
        if len(shape) != 2 or min(shape) < 1:
            raise ValueError(f"shape must be two positive integers, got {self.shape!r}")
        ctype = [str(c).upper() for c in self.wcs.wcs.ctype]
        if not (ctype[0].endswith("CAR") and ctype[1].endswith("CAR")):
            raise ValueError(f"CarGeometry needs a CAR WCS, got {ctype}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "wcs", self.wcs.deepcopy())
        nrows = int(round(180.0 / abs(float(self.wcs.wcs.cdelt[1]))))
        lmax = nrows - 1 if self.lmax is None else int(self.lmax)
        if lmax < 1:
            raise ValueError(f"lmax must be ≥ 1, got {self.lmax!r}")
        if self.fullsky and lmax > nrows - 1:
            raise ValueError(f"lmax = {lmax} exceeds N − 1 = {nrows - 1}, the band-limit the full-sky "
                             f"Fejer-1 grid of {nrows} rows transforms exactly")
        object.__setattr__(self, "lmax", lmax)
        if self.out_lmax is not None:
            object.__setattr__(self, "out_lmax", min(int(self.out_lmax), lmax))

    # ------------------------------------------------------------ construction
    @classmethod
    def from_footprint(cls, res_arcmin: float, dec_range_deg=None, ra_range_deg=None,
                       lmax: int | None = None) -> CarGeometry:
        """The pixels of ``enmap.fullsky_geometry(res, variant="fejer1")`` whose centres lie in
        ``dec_range_deg`` × ``ra_range_deg`` (degrees; None: full range; RA may wrap through
        0°, :mod:`.footprint`). ``res_arcmin`` must divide 180° evenly."""
        shape, wcs = fp.footprint_geometry(fp.rows_per_pi(res_arcmin), dec_range_deg, ra_range_deg)
        return cls(shape, wcs, lmax)

    @classmethod
    def from_map(cls, m, lmax: int | None = None) -> CarGeometry:
        """The geometry of a pixell ``ndmap`` (e.g. from ``enmap.read_map``)."""
        return cls(m.shape[-2:], m.wcs, lmax)

    def _rebuilt(self, nrows: int, lmax: int, out_lmax: int | None = None) -> CarGeometry:
        """This footprint on the full-sky grid of ``nrows`` rows, with new band-limits."""
        dec_range, ra_range = fp.footprint_of(self.shape, self.wcs)
        shape, wcs = fp.footprint_geometry(nrows, dec_range, ra_range)
        return CarGeometry(shape, wcs, lmax, out_lmax)

    # ------------------------------------------------------------------ basics
    @property
    def fullsky(self) -> bool:
        """Whether the map covers the whole sphere."""
        return fp.is_fullsky(self.shape, self.wcs)

    @property
    def nrows_fullsky(self) -> int:
        """N = 180°/Δδ: rows of the full-sky grid at this resolution (its pixel Nyquist)."""
        return int(round(180.0 / abs(float(self.wcs.wcs.cdelt[1]))))

    @property
    def pixel_nyquist(self) -> float:
        """The pixel Nyquist multipole 180·60/res (= N, the number of full-sky rows)."""
        return float(self.nrows_fullsky)

    @property
    def res_arcmin(self):
        """Pixel side in arcmin ((Δδ, Δα) when they differ)."""
        dy, dx = (abs(float(c)) * 60.0 for c in self.wcs.wcs.cdelt[::-1])
        return dy if np.isclose(dy, dx, rtol=1e-12) else (dy, dx)

    @property
    def hshape(self) -> tuple:
        """``(nalm,)`` for band-limit ``lmax``."""
        return (almlib.nalm(self.lmax),)

    @property
    def area(self) -> float:
        """1.0: per-mode power is Re[a b*] (``docs/harmonic_backend.md``, A = 1 per mode)."""
        return 1.0

    @property
    def nyquist(self) -> float:
        """The alm band-limit ``lmax``."""
        return float(self.lmax)

    @property
    def fundamental(self) -> tuple:
        """(1, 1): multipoles are integers."""
        return (1.0, 1.0)

    @property
    def lmap(self) -> np.ndarray:
        """ℓ of every alm (float64, read-only)."""
        cache = self.__dict__.get("_lmap")
        if cache is None:
            cache = almlib.lm_arrays(self.lmax)[0].astype(float)
            cache.setflags(write=False)
            object.__setattr__(self, "_lmap", cache)
        return cache

    @property
    def lmap_int(self) -> np.ndarray:
        """ℓ of every alm as int64 (read-only, shared): the index of ℓ-indexed spectra."""
        return almlib.lm_arrays(self.lmax)[0]

    @property
    def mmap(self) -> np.ndarray:
        """m of every alm (int64, read-only)."""
        return almlib.lm_arrays(self.lmax)[1]

    @property
    def multiplicity(self) -> np.ndarray:
        """1 for m = 0, 2 for m > 0 (the alm stands for m and −m)."""
        return almlib.multiplicity(self.lmax)

    @property
    def kernel_form(self) -> str:
        """``"casimir"``: isotropic factors, L-dependence through powers of L(L+1)."""
        return "casimir"

    @property
    def factor_lmap(self) -> np.ndarray:
        """ℓ = 0 … lmax: kernel factors are isotropic, so they live on ℓ alone (the factor grid)."""
        return np.arange(self.lmax + 1, dtype=float)

    @property
    def casimir(self) -> np.ndarray:
        """ℓ(ℓ+1) on the factor grid: the eigenvalue of −∇² (``Term.lcasimir`` powers of it)."""
        ell = self.factor_lmap
        return ell * (ell + 1.0)

    def spectrum_on_factors(self, cl, fill: float | None = 0.0) -> np.ndarray:
        """An ℓ-indexed spectrum on the factor grid (its values at ℓ = 0 … lmax)."""
        if callable(cl):
            return cl(self.factor_lmap)
        return on_alms(cl, np.arange(self.lmax + 1, dtype=np.int64), fill)

    def factors_on_grid(self, values: np.ndarray) -> np.ndarray:
        """Factor-grid values at every alm (``values[ℓ]``)."""
        return np.take(np.asarray(values), self.lmap_int)

    def pixel_areas(self):
        """Pixel areas in sr (pixell ``pixsizemap``: Δα (sin δ₊ − sin δ₋)), an ndmap."""
        from pixell import enmap

        return enmap.pixsizemap(self.shape, self.wcs, broadcastable=False)

    @property
    def footprint_area_sr(self) -> float:
        """The footprint's area in sr (sum of the pixel areas)."""
        return float(np.sum(self.pixel_areas()))

    @property
    def footprint_lmin(self) -> int:
        """The lowest multipole the footprint resolves, the analogue of a flat patch's
        fundamental 360°/side: ⌈360°/Θ⌉ with Θ the smaller of the footprint's declination
        extent and its RA extent × cos δ at the row nearest the equator; 1 on the full
        sky. Below it pseudo-spectra are the footprint window's leakage (the ILC's spectra
        start there, ``docs/sphere.md``, "ILC on the sphere")."""
        if self.fullsky:
            return 1
        dy, dx = (abs(float(c)) for c in self.wcs.wcs.cdelt[::-1])
        dec = fp.pixel_centres(self.shape, self.wcs)[0]
        cos = float(np.cos(np.deg2rad(np.min(np.abs(dec)))))
        ra_width = self.shape[1] * dx * cos if self.shape[1] * dx < 360.0 else np.inf
        theta = min(self.shape[0] * dy, 180.0, ra_width)
        return max(1, int(np.ceil(360.0 / theta - 1e-9)))

    def dec_ra(self) -> tuple[np.ndarray, np.ndarray]:
        """(declination of each row, RA of each column) of the pixel centres, degrees (RA
        continuous along the columns, as in the WCS)."""
        return fp.pixel_centres(self.shape, self.wcs)

    def posmap(self):
        """pixell ``enmap.posmap``: (dec, ra) of every pixel in radians, shape (2, ny, nx)."""
        from pixell import enmap

        return enmap.posmap(self.shape, self.wcs)

    # ---------------------------------------------------------- identification
    @property
    def grid_key(self) -> tuple:
        """(shape, CDELT, CRPIX, CRVAL, lmax, out_lmax): plain values identifying the grid."""
        w = self.wcs.wcs
        r = lambda a: tuple(round(float(v), 10) for v in a)  # noqa: E731
        return (self.shape, r(w.cdelt), r(w.crpix), r(w.crval), self.lmax, self.out_lmax)

    @property
    def grid_token(self) -> str:
        """``"car:NYxNX@dδ,dα;crpix=…;crval=…;lmax=…"`` for fingerprints."""
        (ny, nx), cdelt, crpix, crval, lmax, out = self.grid_key
        tok = f"car:{ny}x{nx}@{cdelt[1]:.12g},{cdelt[0]:.12g};crpix={crpix[0]:.10g},{crpix[1]:.10g};"
        tok += f"crval={crval[0]:.10g},{crval[1]:.10g};lmax={lmax}"
        return tok + ("" if out is None else f";out={out}")

    def same_grid(self, other, rtol: float = 1e-6) -> bool:
        """Whether ``other`` has the same pixels (shape, and pixel centres within rtol of a
        pixel side); band-limits are not compared."""
        wcs = getattr(other, "wcs", None)
        if wcs is None or tuple(other.shape) != self.shape or not hasattr(wcs, "wcs"):
            return False
        a, b = self.dec_ra(), fp.pixel_centres(self.shape, wcs)
        step = abs(float(self.wcs.wcs.cdelt[1]))
        return bool(all(np.allclose(x, y, rtol=0, atol=rtol * step) for x, y in zip(a, b)))

    # -------------------------------------------------------------- transforms
    def _row_areas(self) -> np.ndarray:
        """The pixel area (sr) of each row in map order (CAR: the same along a row), cached."""
        rows = self.__dict__.get("_rows")
        if rows is None:
            rows = np.asarray(self.pixel_areas())[:, 0].copy()
            rows.setflags(write=False)
            object.__setattr__(self, "_rows", rows)
        return rows

    def _weights(self):
        """Ring weights for a band's map2alm: pixel areas in ducc's ring order (north first)."""
        w = np.asarray(self.pixel_areas())[:, 0]
        return w[::-1] if self.wcs.wcs.cdelt[1] > 0 else w

    def map2harm(self, m: np.ndarray, check: bool = True, lmax: int | None = None,
                 quadrature: bool = False, overwrite: bool = False) -> np.ndarray:
        """a_ℓm = ∫ Y*_ℓm T dΩ (μK·sr^½ for μK maps) up to ``lmax`` (default ``self.lmax``):
        full sky, pixell's exact 2d transform (``quadrature``: the Fejer-1 quadrature
        projection, module doc); band footprint, Σ_i a_i Y*_ℓm(n̂_i) T_i (``overwrite``: ``m``
        is a float64 temporary that may be multiplied by the pixel areas in place, and the
        sum is the adjoint synthesis of that product: one pass over the map fewer); a band
        footprint at a low ``lmax`` (``lowm.use_lowm``) takes the same sum by a matrix DFT
        of its columns (:mod:`.lowm`), one spanning all RA goes to ducc0 directly
        (:mod:`.ringsht`)."""
        from pixell import curvedsky, enmap

        if check:
            m = self.check_map(m, "map")
        lmax = self.lmax if lmax is None else int(lmax)
        if use_lowm(self, lmax):  # low band-limits (the K products): the matrix DFT, same sum
            return lowm_map2alm(self, m, lmax)
        if whole_rings(self):  # all RA: ducc0 on the map itself (no buffer copies, :mod:`.ringsht`)
            own = overwrite and isinstance(m, np.ndarray) and m.dtype == np.float64 and m.flags.c_contiguous
            arr = np.asarray(m) if own else np.array(m, dtype=np.float64, order="C")
            arr *= self._row_areas()[:, None]
            return ring_adjoint(self, arr, lmax)
        if overwrite and not self.fullsky and isinstance(m, np.ndarray) and m.dtype == np.float64:
            arr = np.asarray(m)
            arr *= self._row_areas()[:, None]
            alm = np.zeros(almlib.nalm(lmax), dtype=np.complex128)
            return curvedsky.alm2map(alm, enmap.ndmap(arr, self.wcs), spin=0, adjoint=True, method="cyl",
                                     nthread=sht_threads())
        m = enmap.ndmap(np.asarray(m, dtype=np.float64), self.wcs)
        if self.fullsky:
            method = "cyl" if quadrature else "auto"
            return curvedsky.map2alm(m, lmax=lmax, spin=0, method=method, nthread=sht_threads())
        return curvedsky.map2alm(m, lmax=lmax, spin=0, method="cyl", weights=self._weights(),
                                 nthread=sht_threads())

    def harm2map(self, h: np.ndarray, check: bool = True, overwrite: bool = False) -> np.ndarray:
        """T(n̂) = Σ a_ℓm Y_ℓm(n̂) at the pixel centres (an ndmap; ``overwrite`` is accepted
        for the protocol: the synthesis never modifies ``h``)."""
        from pixell import curvedsky, enmap

        if check:
            h = self.check_harm(h, "harmonic field")
        out = enmap.zeros(self.shape, self.wcs, dtype=np.float64)
        if whole_rings(self):
            return ring_synthesis(self, h, out)
        return curvedsky.alm2map(np.asarray(h, dtype=np.complex128), out, spin=0, nthread=sht_threads())

    def check_map(self, m, name: str = "map") -> np.ndarray:
        """``m`` if it is a finite map of ``shape``, else ValueError naming ``name``."""
        require_shape(m, self.shape, name)
        return m

    def check_harm(self, h, name: str = "harmonic field") -> np.ndarray:
        """``h`` if it is a finite alm array of ``hshape``, else ValueError naming ``name``."""
        return require_shape(h, self.hshape, name, f" (alms of lmax {self.lmax})")

    # --------------------------------------------------------------- resolution
    def resampled(self, lmax_needed: float) -> CarGeometry:
        """The same footprint with alms of band-limit ⌈lmax_needed⌉ on the coarsest grid that
        transforms them exactly (N ≥ ⌈lmax_needed⌉ + 1 rows, 2·3·5-smooth; pixel Nyquist
        180·60/res = N ≥ lmax_needed); ``self`` when nothing changes."""
        lmax = int(np.ceil(float(lmax_needed) - 1e-9))
        nrows = friendly_rows(lmax + 1)
        if nrows == self.nrows_fullsky and lmax == self.lmax and self.out_lmax is None:
            return self
        return self._rebuilt(nrows, lmax)

    def transfer_harm(self, h: np.ndarray, target: CarGeometry) -> np.ndarray:
        """``h`` cropped or zero-padded from this ``lmax`` to ``target.lmax`` (the same sky)."""
        if target.lmax == self.lmax:
            return h
        return almlib.transfer(self.check_harm(h, "harmonic field"), self.lmax, target.lmax)

    def estimator_grid(self, lmax: float, Lmax: float, crop: bool = True) -> CarGeometry:
        """The grid a quadratic estimator multiplies its legs on (``docs/sphere.md``).

        Legs are band-limited to ``lmax``, outputs to ``Lmax``: alms of band-limit
        max(⌈lmax⌉, ⌈Lmax⌉) with ``out_lmax`` = ⌈Lmax⌉, on N ≥ 2⌈lmax⌉ + ⌈Lmax⌉ + 1 rows:
        ``combine_legs`` projects the product of two legs on Y_LM by the Fejer-1 quadrature,
        exact for integrands Y*_LM p q of degree 2 lmax + Lmax < N. (The flat rule, pixel
        Nyquist ≥ lmax + Lmax/2, is not enough on equispaced rings: Fejer-1 integrates
        degree N − 1 exactly where Gauss–Legendre would reach 2N − 1.) ``crop=False``:
        this grid when its rows and ``lmax`` suffice.
        """
        lleg, lout = int(np.ceil(lmax - 1e-9)), int(np.ceil(Lmax - 1e-9))
        lalm = max(lleg, lout)
        need = max(2 * lleg + lout + 1, lalm + 1)
        if not crop and self.nrows_fullsky >= need and self.lmax >= lalm:
            return self
        return self._rebuilt(friendly_rows(need), lalm, lout)

    # --------------------------------------------------------- Fourier-mode mask
    def fourier_mask(self, lx_cut: float = 90.0, ly_cut: float = 50.0) -> np.ndarray:
        """Not a set of alms on the sphere: raises ValueError (use :meth:`apply_fourier_mask`)."""
        raise ValueError("on the sphere the Fourier-mode mask is a map operation: apply it to the CAR map "
                         "with CarGeometry.apply_fourier_mask (the simulations' transfer function accounts "
                         "for it); it is no set of alms")

    def apply_fourier_mask(self, m, lx_cut: float = 90.0, ly_cut: float = 50.0):
        """The CAR map with its 2D-FFT modes |l_x| < lx_cut or |l_y| < ly_cut zeroed (ACT's
        scan-synchronous filter: pixell ``enmap.fft`` of the pixel grid, l from
        ``enmap.laxes``: l_y along declination, l_x along RA with the footprint's mean cos δ)."""
        from pixell import enmap

        m = enmap.ndmap(np.asarray(self.check_map(m, "map"), dtype=np.float64), self.wcs)
        ly, lx = enmap.laxes(self.shape, self.wcs)
        keep = (np.abs(ly)[:, None] >= ly_cut) & (np.abs(lx)[None, :] >= lx_cut)
        return enmap.ifft(enmap.fft(m) * keep).real
