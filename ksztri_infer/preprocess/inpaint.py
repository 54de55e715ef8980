"""Small apodized holes and constrained-Gaussian-realisation inpainting.

For each hole the pixels within ``radius`` of its centre (set H) are replaced by a
draw from the Gaussian conditional distribution given the pixels of a surrounding ring
of width ``context`` (set K):

    x_H = C_HK C_KK⁻¹ x_K + L z,   L Lᵀ = C_HH − C_HK C_KK⁻¹ C_KH,   z ~ N(0, 1),

(``L``: the Cholesky factor) with the pixel covariance ``C(Δ) = ξ(Δ) = ∫ d²l/(2π)² P(l)
e^{i l·Δ}`` computed by one inverse FFT of the map's own smoothed 2D power ``P`` (signal
+ noise, so white noise enters as the zero-lag spike). All holes share the same pixel
offsets (centres rounded to the nearest pixel), so the matrices are factorised once per
map and every hole costs two small matrix products. The filled disc is a realisation of
the same Gaussian field conditioned on its surroundings, so there is no edge for later
Fourier-space steps to ring on and the power spectrum is unbiased (blending filled and
original pixels over a taper would lower the variance in the taper, since the two are
only partly correlated there). For masking instead of filling, :func:`hole_weight` gives
apodized holes (0 inside ``radius``, cosine ramp to 1 over ``apod``). Overlapping holes
are filled in order (a later hole conditions on the already-filled pixels of an earlier
one).

Splits: :func:`inpaint_splits` fills the split average (common sky + mean noise) and
each split's difference from it (pure noise) separately, so the sky filled into a hole
is the same in every split and only the noise differs (as in the data).
"""

from __future__ import annotations

import numpy as np
from scipy import linalg, ndimage

from ..flatsky import ARCMIN, FlatSkyGeometry, apodize
from .noise_power import binned_power, smooth_power_grid

__all__ = ["hole_weight", "ConstrainedInpainter", "inpaint_map", "inpaint_splits", "mean_inpainter",
           "fill_mean_and_differences"]


def _centres(geometry: FlatSkyGeometry, iy, ix):
    ny, nx = geometry.shape
    cy = np.mod(np.rint(np.asarray(iy, float)).astype(np.int64), ny)
    cx = np.mod(np.rint(np.asarray(ix, float)).astype(np.int64), nx)
    return cy, cx


def hole_weight(geometry: FlatSkyGeometry, iy, ix, radius_arcmin: float,
                apod_arcmin: float) -> np.ndarray:
    """Apodized hole weight: 0 within ``radius`` of a centre, cosine ramp to 1 over ``apod``.

    Centres are pixel coordinates (sub-pixel values are rounded). Distances are Euclidean
    on the pixel grid (not periodic).
    """
    if not np.isfinite(radius_arcmin) or radius_arcmin <= 0:
        raise ValueError(f"hole radius_arcmin must be > 0, got {radius_arcmin!r}")
    if not np.isfinite(apod_arcmin) or apod_arcmin < 0:
        raise ValueError(f"hole apod_arcmin must be ≥ 0, got {apod_arcmin!r}")
    keep = np.ones(geometry.shape, bool)
    cy, cx = _centres(geometry, iy, ix)
    if cy.size == 0:
        return keep.astype(float)
    centre = np.zeros(geometry.shape, bool)
    centre[cy, cx] = True
    ry, rx = (r / ARCMIN for r in geometry.res_yx)
    d = ndimage.distance_transform_edt(~centre, sampling=(ry, rx))
    keep = d > radius_arcmin
    return apodize(keep.astype(float), geometry, apod_arcmin)


class ConstrainedInpainter:
    """Conditional-Gaussian hole filler for one map's 2D power ``power2d`` (μK² sr).

    ``fill_arcmin``: radius of the filled disc; ``context_arcmin``: width of the ring of
    known pixels it is conditioned on.
    """

    def __init__(self, geometry: FlatSkyGeometry, power2d: np.ndarray, fill_arcmin: float,
                 context_arcmin: float, jitter: float = 1e-10):
        g = geometry
        if fill_arcmin <= 0 or context_arcmin <= 0:
            raise ValueError(f"fill_arcmin and context_arcmin must be > 0, got {fill_arcmin}, "
                             f"{context_arcmin}")
        p = np.asarray(power2d, float)
        if p.shape != g.hshape or np.any(~np.isfinite(p)) or np.any(p < 0):
            raise ValueError("power2d must be a finite, non-negative half-plane array")
        self.g = g
        xi = g.harm2map(p.astype(complex))  # correlation function at pixel lags
        ry, rx = (r / ARCMIN for r in g.res_yx)
        rout = fill_arcmin + context_arcmin
        ny_, nx_ = int(np.ceil(rout / ry)), int(np.ceil(rout / rx))
        if 2 * ny_ + 1 > g.shape[0] or 2 * nx_ + 1 > g.shape[1]:
            raise ValueError("hole plus context ring is larger than the map")
        dy, dx = np.mgrid[-ny_:ny_ + 1, -nx_:nx_ + 1]
        r = np.hypot(dy * ry, dx * rx)
        hole = r <= fill_arcmin
        ring = (r > fill_arcmin) & (r <= rout)
        self.hy, self.hx = dy[hole], dx[hole]
        self.ky, self.kx = dy[ring], dx[ring]
        ny, nx = g.shape

        def cov(ay, ax, by, bx):
            return xi[np.mod(ay[:, None] - by[None, :], ny), np.mod(ax[:, None] - bx[None, :], nx)]

        ckk = cov(self.ky, self.kx, self.ky, self.kx)
        chk = cov(self.hy, self.hx, self.ky, self.kx)
        chh = cov(self.hy, self.hx, self.hy, self.hx)
        scale = float(xi[0, 0])
        if not scale > 0:
            raise ValueError("map power is zero: nothing to inpaint with")
        ckk = ckk + jitter * scale * np.eye(ckk.shape[0])
        cho = linalg.cho_factor(ckk)
        self.weights = linalg.cho_solve(cho, chk.T).T  # (nh, nk)
        cond = chh - self.weights @ chk.T
        cond = 0.5 * (cond + cond.T)
        self.root = _sqrt_psd(cond, jitter * scale)  # cond = root rootᵀ

    def fill(self, m: np.ndarray, iy, ix, rng: np.random.Generator | None) -> np.ndarray:
        """Copy of ``m`` with each hole's disc replaced by a constrained realisation.

        ``rng=None``: the conditional mean ``C_HK C_KK⁻¹ x_K`` only (no draw), a linear
        operator on ``m``. Two maps filled with the same inpainter and the same draws
        differ, after filling, by the conditional mean of their difference (holes filled
        in the same order), which is how ``docs/foregrounds.md`` ("Holes") isolates the
        foreground residual of an inpainted sky.
        """
        out = np.array(m, dtype=float, copy=True)
        cy, cx = _centres(self.g, iy, ix)
        ny, nx = self.g.shape
        for y, x in zip(cy, cx):
            known = out[np.mod(y + self.ky, ny), np.mod(x + self.kx, nx)]
            fill = self.weights @ known
            if rng is not None:
                fill = fill + self.root @ rng.standard_normal(self.root.shape[1])
            out[np.mod(y + self.hy, ny), np.mod(x + self.hx, nx)] = fill
        return out


def _sqrt_psd(cond: np.ndarray, eps: float) -> np.ndarray:
    """A square root ``L`` with ``L Lᵀ = cond``: the Cholesky factor (of ``cond + eps·1``),
    which is continuous in ``cond``, so that a rounding-level change of the map (a float32
    copy) changes the draws by as little; an eigen-root would rotate freely within the
    degenerate eigenspaces of the symmetric hole. Clipped eigen-root if Cholesky fails."""
    try:
        return linalg.cholesky(cond + eps * np.eye(cond.shape[0]), lower=True)
    except linalg.LinAlgError:
        w, v = np.linalg.eigh(cond)
        return v * np.sqrt(np.clip(w, 0.0, None))


def _power2d(geometry: FlatSkyGeometry, m: np.ndarray, window: int) -> np.ndarray:
    c, p = binned_power(geometry, geometry.map2harm(m))
    return smooth_power_grid(geometry, c, p, window, log=True)


def inpaint_map(geometry: FlatSkyGeometry, m: np.ndarray, iy, ix, radius_arcmin: float,
                context_arcmin: float, rng: np.random.Generator, window: int = 301) -> np.ndarray:
    """Discs of ``radius_arcmin`` at (iy, ix) filled by constrained realisations of the map's
    own smoothed power, conditioned on a ring of width ``context_arcmin``."""
    m = geometry.check_map(m, "map")
    if np.size(iy) == 0:
        return np.array(m, float, copy=True)
    inp = ConstrainedInpainter(geometry, _power2d(geometry, m, window), radius_arcmin,
                               context_arcmin)
    return inp.fill(m, iy, ix, rng)


def mean_inpainter(geometry: FlatSkyGeometry, splits, radius_arcmin: float, context_arcmin: float,
                   window: int = 301) -> ConstrainedInpainter:
    """The inpainter :func:`inpaint_splits` fills the split mean of ``splits`` with (the
    mean's own smoothed power)."""
    mean = np.mean([geometry.check_map(s, f"split {k}") for k, s in enumerate(splits)], axis=0)
    return ConstrainedInpainter(geometry, _power2d(geometry, mean, window), radius_arcmin,
                                context_arcmin)


def inpaint_splits(geometry: FlatSkyGeometry, splits, iy, ix, radius_arcmin: float,
                   context_arcmin: float, rng: np.random.Generator, window: int = 301,
                   return_inpainter: bool = False):
    """Inpaint a channel's split maps: the split mean and each split's difference from it.

    The sky filled into a hole is common to all splits; splits that equal their mean
    (shared-split channels) stay identical. With ``return_inpainter``: ``(maps,
    inpainter)``, the split mean's :class:`ConstrainedInpainter` (:func:`mean_inpainter`;
    None without holes).
    """
    splits = [geometry.check_map(s, f"split {k}") for k, s in enumerate(splits)]
    if np.size(iy) == 0:
        out = [np.array(s, float, copy=True) for s in splits]
        return (out, None) if return_inpainter else out
    mean = np.mean(splits, axis=0)
    inp = ConstrainedInpainter(geometry, _power2d(geometry, mean, window), radius_arcmin,
                               context_arcmin)
    out = fill_mean_and_differences(
        splits, mean, inp.fill(mean, iy, ix, rng), (iy, ix), rng,
        lambda d: ConstrainedInpainter(geometry, _power2d(geometry, d, window), radius_arcmin,
                                       context_arcmin))
    return (out, inp) if return_inpainter else out


def fill_mean_and_differences(splits: list, mean: np.ndarray, mean_filled: np.ndarray, holes_yx,
                              rng: np.random.Generator, inpainter_of) -> list:
    """The splits rebuilt as the filled split mean plus each split's filled difference from
    it, with the differences' noise correlations kept; both backends' inpainting of split
    maps (``docs/preprocess.md``, "Subtraction and inpainting").

    ``inpainter_of(d)`` builds the inpainter of a difference d (called in split order); its
    ``fill`` at the hole centres ``holes_yx`` gives μ (``rng=None``: the conditional mean)
    and f (a draw from ``rng``). The differences d_i = n_i − n̄ of m
    splits are anti-correlated, ⟨d_i d_j⟩ = N(δ_ij − 1/m), and sum to zero; independent
    draws would lose the −N/m, putting N/m of noise power into every cross-split product
    inside the holes (cross-split power S + N/m there instead of S). So in the hole pixels
    split i gets  μ_i − μ̄ + √(m/(m−1)) (r_i − r̄),  r_i = f_i − μ_i: the draws' covariance
    becomes N(δ_ij − 1/m). Outside the holes every split is ``mean_filled + d_i`` as
    before; splits all equal to the mean (a shared channel) get the filled mean itself.
    Memory: the hole pixels only, beyond the output maps."""
    if all(np.max(np.abs(s - mean)) <= 1e-12 * (np.max(np.abs(s)) + 1e-300) for s in splits):
        return [mean_filled.copy() for _ in splits]
    m = len(splits)
    parts = []
    for s in splits:
        d = s - mean
        d_inp = inpainter_of(d)
        mu, f = d_inp.fill(d, *holes_yx, None), d_inp.fill(d, *holes_yx, rng)
        idx = np.flatnonzero((mu != d) | (f != d))
        parts.append((idx, mu.ravel()[idx], f.ravel()[idx]))
        del d, mu, f, d_inp
    holes = np.unique(np.concatenate([p[0] for p in parts]))
    mus, rs = np.empty((m, holes.size)), np.zeros((m, holes.size))
    for i, (s, (idx, mu_v, f_v)) in enumerate(zip(splits, parts)):
        at = np.searchsorted(holes, idx)
        mus[i] = s.ravel()[holes] - mean.ravel()[holes]
        mus[i, at], rs[i, at] = mu_v, f_v - mu_v
    filled = (mus - mus.mean(axis=0)) + np.sqrt(m / (m - 1.0)) * (rs - rs.mean(axis=0))
    out = []
    for i, s in enumerate(splits):
        o = mean_filled + (s - mean)
        np.put(o, holes, mean_filled.ravel()[holes] + filled[i])
        out.append(o)
    return out
