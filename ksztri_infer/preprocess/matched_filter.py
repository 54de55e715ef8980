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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.fft import next_fast_len
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..flatsky import ARCMIN, Binner, FlatSkyGeometry, fft
from ..flatsky.spectra import smooth_binned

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


# ------------------------------------------------------------------ noise power
def binned_power(geometry: FlatSkyGeometry, ha, hb=None, bin_width: float | None = None):
    """Annulus-averaged (cross-)power Re[a b*]/A: returns ``(l_centres, power)``.

    ``bin_width`` defaults to twice the larger fundamental mode. Empty annuli are dropped.
    """
    dl = 2.0 * max(geometry.fundamental) if bin_width is None else float(bin_width)
    if not np.isfinite(dl) or dl <= 0:
        raise ValueError(f"bin_width must be > 0, got {bin_width!r}")
    b = Binner(geometry, np.arange(0.0, geometry.lmap.max() + 2 * dl, dl))
    keep = b.counts > 0
    return b.mode_centers[keep], b.spectrum(ha, hb)[keep]


def smooth_power_ell(geometry: FlatSkyGeometry, centres, power, window: int = 301,
                     log: bool = True) -> np.ndarray:
    """Binned power on integer ℓ (0 … beyond the grid's corner), smoothed by
    :func:`~ksztri_infer.flatsky.spectra.smooth_binned` (log, or as ℓ(ℓ+1)·power)."""
    return smooth_binned(centres, power, int(np.ceil(geometry.lmap.max())) + 2, window, 2, log)


def smooth_power_grid(geometry: FlatSkyGeometry, centres, power, window: int = 301,
                      log: bool = True) -> np.ndarray:
    """:func:`smooth_power_ell` evaluated on the half-plane |l| grid."""
    cl = smooth_power_ell(geometry, centres, power, window, log)
    return np.interp(geometry.lmap, np.arange(cl.size, dtype=float), cl)


def measure_noise_power(geometry: FlatSkyGeometry, harms, window: int = 301,
                        bin_width: float | None = None, weight_w2: float = 1.0) -> np.ndarray:
    """Smoothed auto and cross power of the channels' harmonic maps, ``(n, n, *hshape)``.

    The map's own power is the noise-plus-background of the matched filter (CMB, noise,
    undetected foregrounds). One channel: the log power is smoothed; several: every
    element is smoothed linearly with the same operator (on integer ℓ), so that the
    near-singular CMB-dominated matrices keep their structure, and each ℓ's n×n matrix
    is then made positive definite (eigenvalues floored at 10⁻⁶ of
    the largest) before linear interpolation onto the grid (which keeps it so). The
    result is divided by ``weight_w2`` (the mean of the squared analysis window, w₂).
    """
    n = len(harms)
    cls = None
    for i in range(n):
        for j in range(i, n):
            c, p = binned_power(geometry, harms[i], harms[j], bin_width)
            cl = smooth_power_ell(geometry, c, p, window, log=(n == 1))
            if cls is None:
                cls = np.empty((n, n, cl.size))
            cls[i, j] = cls[j, i] = cl
    if n > 1:
        mats = np.moveaxis(cls, -1, 0)
        w, v = np.linalg.eigh(mats)
        w = np.maximum(w, 1e-6 * w[:, -1:])
        cls = np.moveaxis(np.einsum("lik,lk,ljk->lij", v, w, v), 0, -1)
    ell = np.arange(cls.shape[-1], dtype=float)
    out = np.empty((n, n) + geometry.hshape)
    for i in range(n):
        for j in range(i, n):
            out[i, j] = out[j, i] = np.interp(geometry.lmap, ell, cls[i, j])
    return out / weight_w2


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
        kept = np.asarray(self.kept, bool)
        diag = np.einsum("ii...->i...", nn)
        bad = kept & ~np.all(diag > 0, axis=0)
        kept = kept & ~bad
        if n == 1:
            ninv_f = np.where(kept, f[0] / np.where(kept, diag[0], 1.0), 0.0)[None]
        else:
            if self.noise_inv is None:
                self.noise_inv = inverse_noise(nn, kept, self.regularisation)
            ninv_f = np.einsum("ij...,j...->i...", self.noise_inv, f)
        inv_var = g.integrate(np.sum(f * ninv_f, axis=0))
        if not np.isfinite(inv_var) or inv_var <= 0:
            raise ValueError("matched filter has no signal-to-noise: the template vanishes on the "
                             "modes kept (check the ℓ range, beam and SED)")
        self.sigma = float(1.0 / np.sqrt(inv_var))
        self.psi = ninv_f * self.sigma**2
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


def _windowed_sinc(t, width: float):
    """Gaussian-windowed sinc ``K(t)`` and its first two derivatives (t in pixels)."""
    pt = np.pi * t
    small = np.abs(t) < 1e-4
    ts = np.where(small, 1.0, t)
    sn, cs = np.sin(pt), np.cos(pt)
    # sinc and derivatives; series near 0 (|t| < 1e-4: truncation error < 1e-15)
    s0 = np.where(small, 1.0 - pt**2 / 6.0, sn / (np.pi * ts))
    s1 = np.where(small, -np.pi**2 * t / 3.0, (pt * cs - sn) / (np.pi * ts**2))
    s2 = np.where(small, -np.pi**2 / 3.0 + np.pi**4 * t**2 / 10.0,
                  (-(pt**2) * sn - 2.0 * pt * cs + 2.0 * sn) / (np.pi * ts**3))
    a2 = width * width
    g0 = np.exp(-0.5 * t * t / a2)
    g1 = -t / a2 * g0
    g2 = (t * t / a2 - 1.0) / a2 * g0
    return s0 * g0, s1 * g0 + s0 * g1, s2 * g0 + 2.0 * s1 * g1 + s0 * g2


class FieldEvaluator:
    """Values, gradients and Hessians of a band-limited field at sub-pixel points.

    ``f(x) = (1/A) Σ_half mult · Re[h(l) e^{i l·x}]`` with x in pixel units (times res).

    Default route (``docs/preprocess.md`` "Point-source finding"): the field is
    synthesised exactly on a grid ``upsample`` times finer (zero-padded inverse FFT), so
    that its band occupies at most 1/``upsample`` of the fine grid's Nyquist range, and
    interpolated there with a separable Gaussian-windowed sinc of ``2·radius`` taps per
    axis (Gaussian width ``radius / 6.5`` fine pixels) and its analytic derivatives.
    Against the exact route values, gradients and Hessians agree to ≲10⁻⁶ of their largest
    values (≲10⁻⁵ for beams of ~2 pixels; tested), positions to ≲10⁻⁶ px at 0.5′ pixels.
    ``exact=True``: the exact separable Fourier sums over every half-plane mode (cost
    ∝ n_y · n_x/2 per point); they are also used for calls of at most ``exact_below``
    points while the fine grid has not been built (cheaper than its FFT).
    ``upsample=1`` interpolates the field on its own grid (only for fields with negligible
    power near the Nyquist frequency).
    """

    def __init__(self, geometry: FlatSkyGeometry, harm: np.ndarray, exact: bool = False,
                 upsample: float = 1.5, radius: int = 24, exact_below: int = 32):
        self.g = geometry
        self.harm = harm
        self.exact = bool(exact)
        self.exact_below = int(exact_below)
        if not upsample >= 1.0:
            raise ValueError(f"upsample must be ≥ 1, got {upsample!r}")
        self.upsample = float(upsample)
        self.radius = int(radius)
        self._G = None
        self._fine = None

    # ------------------------------------------------------------- exact route
    @property
    def G(self):
        if self._G is None:
            self._G = self.harm * self.g.multiplicity / self.g.area
        return self._G

    def _parts_exact(self, iy, ix, chunk=256, derivs=True):
        """Exact (6 | 1, ns) values [f, fy, fx, fyy, fxy, fxx] by dense Fourier sums."""
        dy, dx = self.g.res_yx
        lyv, lxv = self.g.lymap[:, 0] * dy, self.g.lxmap[0] * dx  # phase per pixel
        G = self.G
        out = []
        for s in range(0, iy.size, chunk):
            y, x = iy[s:s + chunk], ix[s:s + chunk]
            ey = np.exp(1j * np.outer(lyv, y))  # (ny, ns)
            ex = np.exp(1j * np.outer(lxv, x))  # (nkx, ns)
            if not derivs:
                out.append(np.sum(ey * (G @ ex), 0).real[None])
                continue
            ns = y.size
            v = G @ np.concatenate([ex, 1j * lxv[:, None] * ex, -(lxv[:, None] ** 2) * ex], axis=1)
            v0, v1, v2 = v[:, :ns], v[:, ns:2 * ns], v[:, 2 * ns:]
            ly = lyv[:, None]
            f = np.sum(ey * v0, 0).real
            fy = np.sum(1j * ly * ey * v0, 0).real
            fyy = np.sum(-(ly**2) * ey * v0, 0).real
            fx = np.sum(ey * v1, 0).real
            fxy = np.sum(1j * ly * ey * v1, 0).real
            fxx = np.sum(ey * v2, 0).real
            out.append(np.stack([f, fy, fx, fyy, fxy, fxx]))
        return np.concatenate(out, axis=1) if out else np.zeros((6 if derivs else 1, 0))

    # ------------------------------------------------------------- local route
    @property
    def fine_field(self) -> np.ndarray:
        """The field on the ``upsample``-times finer grid (one zero-padded inverse FFT)."""
        if self._fine is None and self.upsample == 1.0:
            self._fine = self.g.harm2map(self.harm)
        if self._fine is None:
            g = self.g
            ny, nx = g.shape
            fy = int(next_fast_len(int(np.ceil(self.upsample * ny)), real=True))
            fx = int(next_fast_len(int(np.ceil(self.upsample * nx)), real=True))
            fx += fx % 2
            kx = nx // 2 + 1
            h = np.zeros((fy, fx // 2 + 1), complex)
            npos = (ny + 1) // 2  # rows of frequency 0 … ⌈ny/2⌉−1; the rest are negative
            h[:npos, :kx] = self.harm[:npos]
            h[fy - (ny - npos):, :kx] = self.harm[npos:]
            if nx % 2 == 0:
                h[:, kx - 1] *= 0.5  # the coarse Nyquist column (counted once) is interior here
            self._fine = fft.irfft2(h, (fy, fx), scale=(fy * fx) / (ny * nx) / g.pixel_area)
        return self._fine

    def _parts_local(self, iy, ix, chunk=512, derivs=True):
        """(6 | 1, ns) values by windowed-sinc interpolation of the fine-grid field."""
        fm = self.fine_field
        fny, fnx = fm.shape
        sy, sx = fny / self.g.shape[0], fnx / self.g.shape[1]
        r = self.radius
        width = r / 6.5
        taps = np.arange(-r + 1, r + 1)
        out = []
        for s in range(0, iy.size, chunk):
            y, x = iy[s:s + chunk] * sy, ix[s:s + chunk] * sx
            j0, i0 = np.floor(y), np.floor(x)
            ky = _windowed_sinc((y - j0)[:, None] - taps, width)
            kx = _windowed_sinc((x - i0)[:, None] - taps, width)
            rows = np.mod(j0.astype(np.int64)[:, None] + taps, fny)
            cols = np.mod(i0.astype(np.int64)[:, None] + taps, fnx)
            patch = fm[rows[:, :, None], cols[:, None, :]]  # (ns, 2r, 2r)
            a0 = np.einsum("sji,si->sj", patch, kx[0])
            f = np.einsum("sj,sj->s", ky[0], a0)
            if not derivs:
                out.append(f[None])
                continue
            a1 = np.einsum("sji,si->sj", patch, kx[1]) * sx
            a2 = np.einsum("sji,si->sj", patch, kx[2]) * sx**2
            ky1, ky2 = ky[1] * sy, ky[2] * sy**2
            out.append(np.stack([f, np.einsum("sj,sj->s", ky1, a0), np.einsum("sj,sj->s", ky[0], a1),
                                 np.einsum("sj,sj->s", ky2, a0), np.einsum("sj,sj->s", ky1, a1),
                                 np.einsum("sj,sj->s", ky[0], a2)]))
        return np.concatenate(out, axis=1) if out else np.zeros((6 if derivs else 1, 0))

    def _parts(self, iy, ix, derivs=True):
        iy = np.atleast_1d(np.asarray(iy, float))
        ix = np.atleast_1d(np.asarray(ix, float))
        if self.exact or (self._fine is None and iy.size <= self.exact_below):
            return self._parts_exact(iy, ix, derivs=derivs)
        return self._parts_local(iy, ix, derivs=derivs)

    def value(self, iy, ix) -> np.ndarray:
        return self._parts(iy, ix, derivs=False)[0]

    def refine(self, iy, ix, n_iter: int = 4, max_step: float = 1.0):
        """Newton steps to the local maximum near each (iy, ix); returns (iy, ix, value).

        Steps are clipped to ``max_step`` pixels; points whose Hessian is not negative
        definite take a clipped gradient step. The result stays within 1.5 px of the start.
        """
        y0 = np.atleast_1d(np.asarray(iy, float)).copy()
        x0 = np.atleast_1d(np.asarray(ix, float)).copy()
        y, x = y0.copy(), x0.copy()
        for _ in range(n_iter):
            f, fy, fx, fyy, fxy, fxx = self._parts(y, x)
            det = fyy * fxx - fxy**2
            ok = (fyy < 0) & (det > 0)
            with np.errstate(divide="ignore", invalid="ignore"):
                sy = np.where(ok, -(fxx * fy - fxy * fx) / det, 0.0)
                sx = np.where(ok, -(-fxy * fy + fyy * fx) / det, 0.0)
            gn = np.hypot(fy, fx) + 1e-300
            sy = np.where(ok, sy, 0.25 * fy / gn)
            sx = np.where(ok, sx, 0.25 * fx / gn)
            step = np.hypot(sy, sx)
            fac = np.minimum(1.0, max_step / np.maximum(step, 1e-300))
            y, x = y + sy * fac, x + sx * fac
            y = y0 + np.clip(y - y0, -1.5, 1.5)
            x = x0 + np.clip(x - x0, -1.5, 1.5)
        return y, x, self.value(y, x)


# ------------------------------------------------------------------- S/N maps
def disc_footprint(geometry: FlatSkyGeometry, radius_arcmin: float) -> np.ndarray:
    """Boolean disc footprint of radius ``radius_arcmin`` (at least 3×3 pixels)."""
    ry, rx = (r / ARCMIN for r in geometry.res_yx)
    ny = max(1, int(np.ceil(radius_arcmin / ry)))
    nx = max(1, int(np.ceil(radius_arcmin / rx)))
    yy, xx = np.mgrid[-ny:ny + 1, -nx:nx + 1]
    fp = (yy * ry) ** 2 + (xx * rx) ** 2 <= max(radius_arcmin, ry, rx) ** 2 + 1e-12
    fp[ny - 1:ny + 2, nx - 1:nx + 2] = True
    return fp


_GAUSS_CACHE: dict = {}


def _gauss_window(geometry: FlatSkyGeometry, fwhm_arcmin: float) -> np.ndarray:
    """exp(−ℓ²σ²/2) on the half plane (a few recent ones cached: local_rms reuses them)."""
    key = (geometry.shape, tuple(geometry.res_yx), float(fwhm_arcmin))
    win = _GAUSS_CACHE.get(key)
    if win is None:
        sig = fwhm_arcmin * ARCMIN / np.sqrt(8 * np.log(2))
        win = np.exp(-0.5 * geometry.lmap**2 * sig**2)
        win.setflags(write=False)
        if len(_GAUSS_CACHE) >= 4:
            _GAUSS_CACHE.pop(next(iter(_GAUSS_CACHE)))
        _GAUSS_CACHE[key] = win
    return win


def _gauss_smooth(geometry: FlatSkyGeometry, m: np.ndarray, fwhm_arcmin: float) -> np.ndarray:
    h = geometry.map2harm(m)
    h *= _gauss_window(geometry, fwhm_arcmin)
    return geometry.harm2map(h)


def local_rms(geometry: FlatSkyGeometry, fmap: np.ndarray, exclude: np.ndarray,
              scale_arcmin: float, valid: np.ndarray | None = None) -> np.ndarray:
    """Local rms of a filtered map: sqrt(G∗(f² w) / G∗w), G a Gaussian of FWHM ``scale``.

    ``w`` is 1 on ``valid`` pixels outside ``exclude`` (detections), 0 elsewhere. Where
    the local weight is tiny the global rms of the weighted pixels is used.
    """
    w = (~exclude).astype(float)
    if valid is not None:
        w *= valid
    wsum = w.sum()
    if wsum < 16:
        raise ValueError("too few pixels to estimate the filtered-map noise")
    f2w = fmap * fmap
    f2w *= w
    glob = np.sqrt(np.sum(f2w) / wsum)
    var = _gauss_smooth(geometry, f2w, scale_arcmin)
    del f2w
    den = _gauss_smooth(geometry, w, scale_arcmin)
    good = den > 0.05
    np.divide(var, den, out=var, where=good)
    var[~good] = glob**2
    np.maximum(var, 1e-6 * glob**2, out=var)
    return np.sqrt(var, out=var)


def find_peaks(snr: np.ndarray, threshold: float, footprint: np.ndarray,
               valid: np.ndarray | None = None, periodic: bool = True):
    """Local maxima of ``snr`` above ``threshold`` (one per ``footprint``): (iy, ix) arrays.

    A pixel is a peak when it equals the maximum over the (centred, odd-sized) footprint
    around it (deblending radius; neighbours beyond the border wrap, or with
    ``periodic=False`` repeat the edge pixel); plateaus keep all their pixels. Only the
    pixels above the threshold are tested against their footprint neighbours — the same
    peaks as a full maximum filter (``docs/preprocess.md`` "Matched filter").
    Sorted by decreasing S/N.
    """
    snr = np.asarray(snr)
    cand = snr > threshold
    if valid is not None:
        cand &= valid
    iy, ix = np.nonzero(cand)
    ny, nx = snr.shape
    fp = np.asarray(footprint, bool)
    oy, ox = np.nonzero(fp)
    oy, ox = oy - fp.shape[0] // 2, ox - fp.shape[1] // 2
    near = np.argsort(oy.astype(float) ** 2 + ox.astype(float) ** 2, kind="stable")
    v = snr[iy, ix]
    for dy, dx in zip(oy[near], ox[near]):  # nearest neighbours first: most candidates fail early
        if dy == 0 and dx == 0:
            continue
        if periodic:
            yy, xx = np.mod(iy + dy, ny), np.mod(ix + dx, nx)
        else:
            yy, xx = np.clip(iy + dy, 0, ny - 1), np.clip(ix + dx, 0, nx - 1)
        keep = v >= snr[yy, xx]
        iy, ix, v = iy[keep], ix[keep], v[keep]
    order = np.argsort(-snr[iy, ix], kind="stable")
    return iy[order], ix[order]


# ------------------------------------------------------------- amplitude fits
def fit_amplitudes(geometry: FlatSkyGeometry, mf: MatchedFilter, fharm: np.ndarray, iy, ix,
                   radius_px: float, evaluator: FieldEvaluator | None = None):
    """Joint least-squares amplitudes of objects at (iy, ix) from the filtered field.

    For the matched filter the filtered values obey ``f_i = Σ_j K(x_i − x_j) A_j + n_i``
    with K the filtered unit response (K(0) = 1) and Cov(n) = σ² K, so the generalised
    least-squares amplitudes are ``A = K⁻¹ f`` with Cov(A) = σ² K⁻¹. K is built for pairs
    closer than ``radius_px`` (beyond it the response is negligible) and solved per
    connected group. Returns ``(A, err_factor)`` with err = σ · err_factor. ``evaluator``: a
    :class:`FieldEvaluator` of ``fharm`` the caller already has (saves its set-up).
    """
    iy, ix = np.asarray(iy, float), np.asarray(ix, float)
    n = iy.size
    if n == 0:
        return np.zeros(0), np.zeros(0)
    f = (FieldEvaluator(geometry, fharm) if evaluator is None else evaluator).value(iy, ix)
    ny, nx = geometry.shape
    tree = cKDTree(np.column_stack([np.mod(iy, ny), np.mod(ix, nx)]), boxsize=[ny, nx])
    pairs = tree.query_pairs(radius_px, output_type="ndarray")
    if pairs.size == 0:
        return f, np.ones(n)
    ev = mf.kernel_evaluator
    k0 = ev.value(0.0, 0.0)[0]
    kij = ev.value(iy[pairs[:, 0]] - iy[pairs[:, 1]], ix[pairs[:, 0]] - ix[pairs[:, 1]]) / k0
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    vals = np.concatenate([kij, kij, np.ones(n)])
    kmat = sparse.csr_matrix((vals, (rows, cols)), shape=(n, n))
    ncomp, labels = connected_components(kmat, directed=False)
    amp = f.copy()
    err = np.ones(n)
    for c in np.unique(labels[np.bincount(labels)[labels] > 1]):
        idx = np.nonzero(labels == c)[0]
        block = kmat[idx][:, idx].toarray()
        try:
            inv = np.linalg.inv(block)
        except np.linalg.LinAlgError:
            continue  # degenerate blend: keep the filter amplitudes
        amp[idx] = inv @ f[idx]
        err[idx] = np.sqrt(np.maximum(np.diag(inv), 1.0))
    return amp, err
