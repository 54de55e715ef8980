"""Sub-pixel values, gradients and Hessians of a band-limited filtered field.

Peak refinement and amplitude fits of the matched filter (``docs/preprocess.md``
"Point-source finding") evaluate the filtered field between pixels: exactly, by separable
Fourier sums over the half-plane modes, or from its exact synthesis on a finer grid with
a windowed-sinc interpolation (:class:`FieldEvaluator`). Positions are flat-grid pixel
coordinates (row ``iy``, column ``ix``), so this is flat-sky machinery
(:class:`~ksztri_infer.flatsky.geometry.FlatSkyGeometry`; ``docs/harmonic_backend.md``,
"What stays flat"). Conventions: ``T(l) = Δ² FFT[T]`` on the half plane.
"""

from __future__ import annotations

import numpy as np
from scipy.fft import next_fast_len

from ..flatsky import FlatSkyGeometry, fft

__all__ = ["FieldEvaluator"]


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
