"""S/N maps, peak finding and joint amplitude fits of matched-filtered maps.

``docs/preprocess.md`` ("Matched filter", "Point-source finding"): local rms of a filtered
map (Gaussian smoothing of f² over the non-detections, ``geometry.filter_harm``), peaks
above a threshold within a deblending footprint, and the joint least-squares amplitudes of
neighbouring objects from the filtered unit response. Positions are flat-grid pixel
coordinates (row ``iy``, column ``ix``), footprints are in pixels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..flatsky import ARCMIN, FlatSkyGeometry
from .field_eval import FieldEvaluator

if TYPE_CHECKING:
    from .matched_filter import MatchedFilter

__all__ = ["disc_footprint", "local_rms", "find_peaks", "fit_amplitudes", "joint_solve"]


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
    key = (geometry.grid_key, float(fwhm_arcmin))
    win = _GAUSS_CACHE.get(key)
    if win is None:
        sig = fwhm_arcmin * ARCMIN / np.sqrt(8 * np.log(2))
        win = geometry.spectrum_on_grid(lambda ell: np.exp(-0.5 * ell**2 * sig**2))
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
#: joint fits of blends whose response matrix K is worse conditioned than this are
#: degenerate (near-coincident peaks: A = K⁻¹ f would multiply the noise by ~ √cond —
#: 10¹³ Jy "sources" on one default-sky patch, docs/preprocess.md); they keep the filter
#: amplitudes
MAX_BLEND_CONDITION = 1e6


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
    return joint_solve(f, pairs, kij)


def joint_solve(f: np.ndarray, pairs: np.ndarray, kij: np.ndarray):
    """``(A, err_factor)`` of :func:`fit_amplitudes` from the filtered values ``f`` at the
    objects, the close ``pairs`` (m, 2) and the normalised unit response ``kij`` (K(0) = 1)
    between them: ``A = K⁻¹ f`` per connected group, err factor √diag K⁻¹ (≥ 1); groups
    worse conditioned than :data:`MAX_BLEND_CONDITION` keep ``f`` (both backends)."""
    n = f.size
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
        if np.linalg.cond(block) > MAX_BLEND_CONDITION:
            continue  # degenerate blend (near-coincident peaks): keep the filter amplitudes
        try:
            inv = np.linalg.inv(block)
        except np.linalg.LinAlgError:
            continue  # degenerate blend: keep the filter amplitudes
        amp[idx] = inv @ f[idx]
        err[idx] = np.sqrt(np.maximum(np.diag(inv), 1.0))
    return amp, err
