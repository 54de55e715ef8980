"""Constrained-Gaussian-realisation inpainting of spherical-cap holes on CAR maps.

The flat method of :mod:`.inpaint` transferred to the sphere
(``docs/sphere.md``, "Sources on the sphere"): the pixels H within ``radius``
(great-circle distance) of a hole's centre are replaced by a draw from the Gaussian
conditional distribution given the pixels K of the ring out to ``radius + context``,

    x_H = C_HK C_KK⁻¹ x_K + L z,   L Lᵀ = C_HH − C_HK C_KK⁻¹ C_KH,

with the pixel covariance of an isotropic field, C_ij = ξ(θ_ij) + v δ_ij:
ξ(θ) = Σ_ℓ (2ℓ+1)/(4π) C_ℓ P_ℓ(cos θ) from the map's own smoothed pseudo-spectrum / w₂
(ℓ ≥ 2) at the great-circle separations, and v_i the pixel variance the alms do not hold:
white noise of level w (μK² sr) has the pixel variance w/a_i (a_i the pixel area), of
which the alms to lmax hold w (lmax + 1)²/(4π) (~π/4 of it at the equator), so
v_i = w [1/a_i − (lmax + 1)²/(4π)] (≥ 0), with w the spectrum's mean over the top 5 % of
its multipoles (where white noise dominates beam-convolved maps). The row of a CAR pixel fixes its geometry
(RA shifts are a symmetry), so the factorisations are cached per centre row (and border
cut). Centres are pixels (rounded, as on the flat grid); holes are filled in order.
"""

from __future__ import annotations

import numpy as np
from scipy import linalg

from ..flatsky import ARCMIN
from .inpaint import _sqrt_psd, fill_mean_and_differences
from .sphere_filter import RadialProfile, angular_distance, pixel_radec

__all__ = ["CarInpainter", "car_inpainter", "inpaint_splits_car"]


class CarInpainter:
    """Conditional-Gaussian filler of discs of ``fill_arcmin`` conditioned on a ring of
    ``context_arcmin`` for the power ``cl`` (ℓ-indexed, μK² sr) plus a white pixel variance
    ``white`` (μK²) on a CAR ``geometry``."""

    def __init__(self, geometry, cl, white: float, fill_arcmin: float, context_arcmin: float,
                 jitter: float = 1e-8):
        """``white``: the white-noise level w (μK² sr) whose pixel variance beyond the alms
        is added on the diagonal (module doc)."""
        if fill_arcmin <= 0 or context_arcmin <= 0:
            raise ValueError(f"fill_arcmin and context_arcmin must be > 0, got {fill_arcmin}, "
                             f"{context_arcmin}")
        self.g = geometry
        self.fill_r, self.out_r = fill_arcmin * ARCMIN, (fill_arcmin + context_arcmin) * ARCMIN
        cdelt = np.abs(np.asarray(geometry.wcs.wcs.cdelt, float)) * np.pi / 180.0
        self.xi = RadialProfile.from_harm(cl, 2.0 * self.out_r + 4 * cdelt[1], cdelt[1] / 16.0)
        self.white = max(float(white), 0.0)
        band = (int(np.size(cl))) ** 2 / (4 * np.pi)  # (lmax + 1)²/(4π)
        rows = np.asarray(geometry.pixel_areas())[:, 0]
        self.row_excess = np.maximum(self.white * (1.0 / rows - band), 0.0)
        self.scale = float(self.xi.values[0]) + float(np.max(self.row_excess, initial=0.0))
        if not self.scale > 0:
            raise ValueError("map power is zero: nothing to inpaint with")
        self.jitter = jitter
        self.ny_ = int(np.ceil(self.out_r / cdelt[1])) + 1
        self._cache: dict = {}

    def _offsets(self, row: int, col: int):
        """Pixel offsets (dy, dx) of the box around a centre, the inside ones, and the
        hole/ring selection by great-circle distance."""
        ny, nx = self.g.shape
        dec_c = pixel_radec(self.g, row, col)[0]
        cdelt = np.abs(np.asarray(self.g.wcs.wcs.cdelt, float)) * np.pi / 180.0
        cos = max(float(np.cos(min(abs(dec_c) + self.out_r, 0.5 * np.pi - 1e-3))), 1e-3)
        nx_ = min(int(np.ceil(self.out_r / (cdelt[0] * cos))) + 1, nx // 2)
        dy, dx = np.mgrid[-self.ny_:self.ny_ + 1, -nx_:nx_ + 1].reshape(2, -1)
        inside = (row + dy >= 0) & (row + dy < ny) & (col + dx >= 0) & (col + dx < nx)
        return dy[inside], dx[inside]

    def _factors(self, row: int, col: int):
        dy, dx = self._offsets(row, col)
        key = (row, dy.size, int(dx.min()), int(dx.max()), int(dy.min()), int(dy.max()))
        got = self._cache.get(key)
        if got is not None:
            return got
        dec, ra = pixel_radec(self.g, row + dy, col + dx)
        dec0, ra0 = pixel_radec(self.g, row, col)
        t = angular_distance(dec0, ra0, dec, ra)
        hole, ring = t <= self.fill_r, (t > self.fill_r) & (t <= self.out_r)
        pts = np.concatenate([np.nonzero(hole)[0], np.nonzero(ring)[0]])
        nh = int(hole.sum())
        sep = angular_distance(dec[pts][:, None], ra[pts][:, None], dec[pts][None], ra[pts][None])
        cov = self.xi(sep) + np.diag(self.row_excess[row + dy[pts]])
        chh, chk, ckk = cov[:nh, :nh], cov[:nh, nh:], cov[nh:, nh:]
        weights = linalg.cho_solve(_cho(ckk, self.jitter * self.scale), chk.T).T
        cond = chh - weights @ chk.T
        root = _sqrt_psd(0.5 * (cond + cond.T), self.jitter * self.scale)
        got = (dy[pts[:nh]], dx[pts[:nh]], dy[pts[nh:]], dx[pts[nh:]], weights, root)
        self._cache[key] = got
        return got

    def fill(self, m, iy, ix, rng: np.random.Generator | None) -> np.ndarray:
        """Copy of ``m`` with each hole's cap replaced by a constrained realisation
        (``rng=None``: the conditional mean only), holes in order."""
        out = np.array(m, dtype=float, copy=True)
        cy = np.rint(np.asarray(iy, float)).astype(np.int64)
        cx = np.rint(np.asarray(ix, float)).astype(np.int64)
        for y, x in zip(cy, cx):
            hy, hx, ky, kx, weights, root = self._factors(int(y), int(x))
            fill = weights @ out[y + ky, x + kx]
            if rng is not None:
                fill = fill + root @ rng.standard_normal(root.shape[1])
            out[y + hy, x + hx] = fill
        return out


def _cho(ckk: np.ndarray, eps: float):
    """Cholesky factor of ``ckk`` + eps·1, the ridge raised ×100 (to 10⁻² of the scale at
    most) while it fails: the linearly interpolated ξ(θ) table is positive definite only to
    its interpolation error."""
    for k in range(5):
        try:
            return linalg.cho_factor(ckk + eps * 100.0**k * np.eye(ckk.shape[0]))
        except linalg.LinAlgError:
            continue
    raise ValueError("inpainting: the ring's pixel covariance is not positive definite")


def car_inpainter(search, m, fill_arcmin: float, context_arcmin: float) -> CarInpainter:
    """The :class:`CarInpainter` of map ``m``: its own smoothed pseudo-spectrum of W·m / w₂
    from ℓ = 2 and the white level of its top 5 % of multipoles (module doc)."""
    cl = np.array(search.noise([search.harm(m)])[0, 0], float)
    cl[:2] = 0.0
    white = float(np.mean(cl[int(0.95 * (cl.size - 1)):]))
    return CarInpainter(search.geometry, cl, white, fill_arcmin, context_arcmin)


def inpaint_splits_car(search, splits, iy, ix, fill_arcmin: float, context_arcmin: float,
                       rng: np.random.Generator):
    """:func:`.inpaint.inpaint_splits` on CAR maps: the split mean filled with its own
    inpainter, each split's difference from it with the difference's; returns ``(maps,
    the mean's inpainter)`` (None without holes)."""
    splits = [np.asarray(s, float) for s in splits]
    if np.size(iy) == 0:
        return [s.copy() for s in splits], None
    mean = np.mean(splits, axis=0)
    inp = car_inpainter(search, mean, fill_arcmin, context_arcmin)
    out = fill_mean_and_differences(splits, mean, inp.fill(mean, iy, ix, rng), (iy, ix), rng,
                                    lambda d: car_inpainter(search, d, fill_arcmin, context_arcmin))
    return out, inp
