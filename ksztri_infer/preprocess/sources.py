"""Matched-filter point-source finding in one channel, catalogues and beam-convolved models.

A point source of flux S (Jy) at ν adds ``S · u_ν · B_ℓ e^{−i l·x₀}`` to the harmonic map
(``u_ν`` = μK_CMB per Jy/sr, :func:`ksztri_infer.seds.uk_per_jy_sr`; the Δ² of the map2harm
convention makes a pixel-sized delta of S/Δ² Jy/sr carry flux S). The filter is
``ψ ∝ B_ℓ / N_ℓ`` (:mod:`.matched_filter`), normalised so the filtered map is the flux in
Jy at a source; its noise σ is ``(∫ d²l/(2π)² B² u² / N)^{−1/2}``, or the local rms of the
filtered map (inhomogeneous depth) when ``local_noise_arcmin`` is set.

Procedure (:func:`find_point_sources`): (1) N from the map's own smoothed power;
(2) detect S/N > threshold peaks; (3) re-measure N on the map minus the pass-1 models
(bright sources no longer inflate it) and detect again on the original map; (4) sub-pixel
positions from Newton steps on the band-limited filtered field; (5) joint least-squares
amplitudes of neighbours (deblending of fluxes). Catalogue units: mJy, arcmin, degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..flatsky import ARCMIN, FlatSkyGeometry, gaussian_beam
from ..harmonic import HarmonicBackend
from .field_eval import FieldEvaluator
from .matched_filter import MatchedFilter, delta_harm
from .noise_power import measure_noise_power
from .peaks import disc_footprint, find_peaks, fit_amplitudes, local_rms

__all__ = [
    "FilterSettings",
    "beam_grid",
    "kept_modes",
    "detect",
    "Detections",
    "find_point_sources",
    "sidelobe_level",
    "point_source_model_harm",
    "source_table",
]


@dataclass(frozen=True)
class FilterSettings:
    """Shared matched-filter settings.

    ``lmin``/``lmax``: multipole range kept (lmax None = the grid's Nyquist);
    ``fourier_mask``: (lx_cut, ly_cut) stripes dropped, or None; ``smooth_window``:
    Savitzky–Golay window (in ℓ) for the noise power; ``bin_width``: annulus width for it
    (None = two fundamentals); ``local_noise_arcmin``: FWHM of the local-rms smoothing
    (None = the global analytic σ); ``periodic``: maps are periodic (simulations) —
    otherwise peaks within ``edge_arcmin`` of the border are dropped.
    """

    lmin: float = 100.0
    lmax: float | None = None
    fourier_mask: tuple | None = None
    smooth_window: int = 301
    bin_width: float | None = None
    local_noise_arcmin: float | None = 30.0
    periodic: bool = True
    edge_arcmin: float = 0.0
    passes: int = 2


def beam_grid(geometry: HarmonicBackend, fwhm_arcmin: float) -> np.ndarray:
    """Gaussian beam B_ℓ on the harmonic grid (the half plane)."""
    lmax = int(np.ceil(geometry.lmap.max())) + 2
    return geometry.spectrum_on_grid(gaussian_beam(fwhm_arcmin, lmax))


def kept_modes(geometry: HarmonicBackend, s: FilterSettings) -> np.ndarray:
    """Boolean harmonic array of the modes the filter uses: lmin ≤ ℓ ≤ lmax (None: the
    grid's Nyquist) and, with ``s.fourier_mask``, outside the Fourier-mask stripes."""
    lmax = geometry.nyquist if s.lmax is None else s.lmax
    if not (0 <= s.lmin < lmax):
        raise ValueError(f"filter lmin ({s.lmin}) must be ≥ 0 and below lmax ({lmax})")
    kept = (geometry.lmap >= s.lmin) & (geometry.lmap <= lmax)
    if s.fourier_mask is not None:
        kept &= geometry.fourier_mask(*s.fourier_mask)
    return kept


@dataclass
class Detections:
    """Peaks of one filter (family): sub-pixel positions (pixel units), amplitudes, noise."""

    iy: np.ndarray
    ix: np.ndarray
    amp: np.ndarray
    err: np.ndarray
    snr: np.ndarray
    extra: dict

    def __len__(self):
        return self.iy.size

    def select(self, sel) -> Detections:
        return Detections(self.iy[sel], self.ix[sel], self.amp[sel], self.err[sel], self.snr[sel],
                          {k: np.asarray(v)[sel] for k, v in self.extra.items()})


def _valid_region(geometry: FlatSkyGeometry, s: FilterSettings, valid):
    v = np.ones(geometry.shape, bool) if valid is None else np.asarray(valid, bool)
    if not s.periodic and s.edge_arcmin > 0:
        ry, rx = (r / ARCMIN for r in geometry.res_yx)
        ey, ex = int(np.ceil(s.edge_arcmin / ry)), int(np.ceil(s.edge_arcmin / rx))
        v = v.copy()
        v[:ey] = v[-ey:] = False
        v[:, :ex] = v[:, -ex:] = False
    return v


def dilate(geometry: FlatSkyGeometry, mask: np.ndarray, radius_arcmin: float) -> np.ndarray:
    """Pixels within ``radius_arcmin`` of a True pixel of ``mask`` (Euclidean distance).

    No wrap at the border. Painted directly: the mask's horizontal runs are widened, row
    offset by row offset, by the half-width of the disc at that offset (a difference array
    summed along x) — the same set as thresholding the exact Euclidean distance transform
    (``docs/preprocess.md`` "Matched filter"), at a cost ∝ runs × disc rows.
    """
    mask = np.asarray(mask, bool)
    if not mask.any():
        return mask.copy()
    ry, rx = (r / ARCMIN for r in geometry.res_yx)
    ny, nx = mask.shape
    r = float(radius_arcmin)
    my = int(np.floor(r / ry)) + 1
    mx = int(np.floor(r / rx)) + 1
    dys = np.arange(-my, my + 1)
    dxs = np.arange(0, mx + 1)
    # the distance as the Euclidean distance transform computes it (sampled offsets squared)
    ty, tx = dys[:, None] * ry, dxs[None, :] * rx
    inside = np.sqrt(ty * ty + tx * tx) <= r
    half = inside.sum(axis=1) - 1  # largest |dx| inside at each dy (−1: none)
    edges = np.diff(mask.astype(np.int8), axis=1, prepend=np.int8(0), append=np.int8(0))
    ys, starts = np.nonzero(edges == 1)
    _, ends = np.nonzero(edges == -1)  # exclusive; row-major order pairs them with the starts
    width = nx + 1
    up, down = [], []
    for dy, w in zip(dys, half):
        if w < 0:
            continue
        yy = ys + dy
        ok = (yy >= 0) & (yy < ny)
        base = yy[ok] * width
        up.append(base + np.maximum(starts[ok] - w, 0))
        down.append(base + np.minimum(ends[ok] + w, nx))
    acc = np.zeros(ny * width, np.int32)
    np.add.at(acc, np.concatenate(up), 1)
    np.add.at(acc, np.concatenate(down), -1)
    return np.cumsum(acc.reshape(ny, width), axis=1, dtype=np.int32)[:, :nx] > 0


def snr_map(geometry: FlatSkyGeometry, mf: MatchedFilter, fmap: np.ndarray, threshold: float,
            s: FilterSettings, exclude_arcmin: float, valid=None, local=None):
    """(S/N map, noise map) of a filtered map: global σ or the local rms of non-detections.

    ``local``: the local-rms function ``(fmap, exclude, scale_arcmin, valid)`` (default
    :func:`.peaks.local_rms` on ``geometry``; CAR maps pass the sphere's, with ``geometry``
    a :class:`~.sphere_filter.PixelScale`)."""
    if s.local_noise_arcmin is None:
        return fmap / mf.sigma, np.full(geometry.shape, mf.sigma)
    absf = np.abs(fmap)
    rms = previous = None
    for _ in range(2):
        exclude = dilate(geometry, absf > threshold * (mf.sigma if rms is None else rms), exclude_arcmin)
        if np.mean(exclude | ~valid) > 0.5:  # too crowded for a local estimate: global σ
            return fmap / mf.sigma, np.full(geometry.shape, mf.sigma)
        if previous is not None and np.array_equal(exclude, previous):
            break  # the same weights give the same local rms
        if local is None:
            rms = local_rms(geometry, fmap, exclude, s.local_noise_arcmin, valid)
        else:
            rms = local(fmap, exclude, s.local_noise_arcmin, valid)
        previous = exclude
    return fmap / rms, rms


def detect(geometry: FlatSkyGeometry, mf: MatchedFilter, harms, threshold: float,
           deblend_arcmin: float, s: FilterSettings, valid=None, joint_radius_arcmin=None):
    """Filter, S/N map, peaks, sub-pixel refinement and (optionally joint) amplitudes.

    Returns ``(Detections, snr_map)``; amplitudes in the filter's units.
    """
    det, snr, _ = _detect(geometry, mf, harms, threshold, deblend_arcmin, s, valid,
                          joint_radius_arcmin)
    return det, snr


def _detect(geometry, mf, harms, threshold, deblend_arcmin, s, valid=None, joint_radius_arcmin=None):
    """:func:`detect`, also returning the filtered field's :class:`FieldEvaluator`."""
    fharm = mf.filter_harm(harms)
    fmap = geometry.harm2map(fharm)
    valid = _valid_region(geometry, s, valid)
    snr, rms = snr_map(geometry, mf, fmap, threshold, s, 2 * deblend_arcmin, valid)
    iy, ix = find_peaks(snr, threshold, disc_footprint(geometry, deblend_arcmin), valid,
                        periodic=s.periodic)
    noise = rms[iy, ix]
    ev = FieldEvaluator(geometry, fharm)
    y, x, val = ev.refine(iy, ix)
    err = noise.copy()
    if joint_radius_arcmin and iy.size > 1:
        rpx = joint_radius_arcmin * ARCMIN / min(geometry.res_yx)
        val, fac = fit_amplitudes(geometry, mf, fharm, y, x, rpx, ev)
        err = noise * fac
    det = Detections(y, x, val, err, val / noise,
                     {"peak_snr": snr[iy, ix], "err_factor": err / np.maximum(noise, 1e-300)})
    return det, snr, ev


def point_source_model_harm(geometry: FlatSkyGeometry, det: Detections, beam2d: np.ndarray,
                            uk_per_jy_sr: float) -> np.ndarray:
    """Harmonic model Σ S_i u B_ℓ e^{−i l·x_i} (μK_CMB·sr) of detections with flux in Jy."""
    return delta_harm(geometry, det.iy, det.ix, det.amp) * (beam2d * uk_per_jy_sr)


def find_point_sources(geometry: FlatSkyGeometry, harm: np.ndarray, fwhm_arcmin: float,
                       uk_per_jy_sr: float, settings: FilterSettings | None = None,
                       threshold: float = 4.0, deblend_arcmin: float | None = None,
                       valid=None, w2: float = 1.0):
    """Point sources in one channel's (coadded) harmonic map ``harm`` (μK_CMB·sr).

    Returns ``(Detections, snr_map, filter)``; ``Detections.amp``/``err`` are in Jy.
    ``deblend_arcmin`` (default the beam FWHM) is the radius within which only the
    highest peak is kept; neighbours within 3 FWHM get joint amplitudes.
    """
    s = FilterSettings() if settings is None else settings
    if not np.isfinite(threshold) or threshold <= 0:
        raise ValueError(f"threshold must be > 0, got {threshold!r}")
    if not np.isfinite(uk_per_jy_sr) or uk_per_jy_sr <= 0:
        raise ValueError(f"uk_per_jy_sr must be > 0, got {uk_per_jy_sr!r}")
    deblend = fwhm_arcmin if deblend_arcmin is None else float(deblend_arcmin)
    beam = beam_grid(geometry, fwhm_arcmin)
    kept = kept_modes(geometry, s)
    template = (beam * uk_per_jy_sr)[None]
    search = _Search(geometry, harm, beam, uk_per_jy_sr, threshold, deblend, s, valid, 3 * fwhm_arcmin)
    current = harm
    det = snr = mf = None
    n_pass = max(1, s.passes)
    for k in range(n_pass):
        noise = measure_noise_power(geometry, [current], s.smooth_window, s.bin_width, w2)
        mf = MatchedFilter(geometry, template, noise, kept)
        det, snr, ev = _detect(geometry, mf, [harm], threshold, deblend, s, valid,
                               joint_radius_arcmin=search.joint)
        det, snr = _clean_sidelobes(search, mf, det, snr, ev)
        if k + 1 < n_pass:  # the map minus this pass's models feeds the next noise estimate
            current = harm - point_source_model_harm(geometry, det, beam, uk_per_jy_sr)
    return det, snr, mf


def sidelobe_level(geometry: FlatSkyGeometry, mf: MatchedFilter, radius_arcmin: float) -> float:
    """Largest |filtered unit response| beyond ``radius_arcmin`` (fraction of the peak)."""
    k = mf.kernel_map
    ny, nx = geometry.shape
    ry, rx = (r / ARCMIN for r in geometry.res_yx)
    yy = np.minimum(np.arange(ny), ny - np.arange(ny))[:, None] * ry
    xx = np.minimum(np.arange(nx), nx - np.arange(nx))[None, :] * rx
    far = np.hypot(yy, xx) > radius_arcmin
    return float(np.max(np.abs(k[far])) / k[0, 0])


@dataclass(frozen=True, eq=False)
class _Search:
    """What one channel's point-source search keeps fixed across its passes: the map
    ``harm`` (μK_CMB·sr), the beam B_ℓ on the half plane, ``u`` (μK_CMB per Jy/sr), the S/N
    ``threshold``, the deblending radius and the joint-amplitude radius (arcmin), the
    filter settings and the region ``valid`` for detections (None: everywhere)."""

    geometry: FlatSkyGeometry
    harm: np.ndarray
    beam: np.ndarray
    u: float
    threshold: float
    deblend: float
    settings: FilterSettings
    valid: np.ndarray | None
    joint: float


def _clean_sidelobes(search: _Search, mf, det, snr, evaluator=None):
    """Remove peaks that are filter sidelobes of bright sources (a one-step CLEAN).

    Sources bright enough for their filtered sidelobes (level ``ε``) to pass half the
    threshold (S/N > threshold / 2ε) are subtracted; peaks are searched again in the
    residual, and the union (bright + residual peaks farther than ``deblend`` from a bright
    one) gets joint amplitudes from the original map (``evaluator``: the
    :class:`FieldEvaluator` of its filtered field, when the caller has it).
    """
    geometry, harm, beam, u = search.geometry, search.harm, search.beam, search.u
    threshold, deblend, s, valid, joint = (search.threshold, search.deblend, search.settings,
                                           search.valid, search.joint)
    eps = sidelobe_level(geometry, mf, deblend)
    bright = det.snr > threshold / max(2 * eps, 1e-12)
    if not np.any(bright):
        return det, snr
    b = det.select(bright)
    resid = harm - point_source_model_harm(geometry, b, beam, u)
    faint, snr_r = detect(geometry, mf, [resid], threshold, deblend, s, valid)
    if len(faint):
        ny, nx = geometry.shape
        dy = np.abs(faint.iy[:, None] - b.iy[None, :])
        dx = np.abs(faint.ix[:, None] - b.ix[None, :])
        dy, dx = np.minimum(dy, ny - dy), np.minimum(dx, nx - dx)
        ry, rx = (r / ARCMIN for r in geometry.res_yx)
        near = np.any(np.hypot(dy * ry, dx * rx) < deblend, axis=1)
        faint = faint.select(~near)
    iy = np.concatenate([b.iy, faint.iy])
    ix = np.concatenate([b.ix, faint.ix])
    fharm = mf.filter_harm([harm]) if evaluator is None else evaluator.harm
    rpx = joint * ARCMIN / min(geometry.res_yx)
    amp, fac = fit_amplitudes(geometry, mf, fharm, iy, ix, rpx, evaluator)
    # b.err already carries its joint-fit factor; use the raw local noise for both
    raw = np.concatenate([b.err / np.maximum(_err_factor(b), 1.0), faint.err])
    err = raw * fac
    keep = amp / raw > threshold
    out = Detections(iy, ix, amp, err, amp / raw,
                     {"peak_snr": np.concatenate([b.extra["peak_snr"], faint.extra["peak_snr"]]),
                      "err_factor": fac})
    order = np.argsort(-out.snr[keep], kind="stable")
    return out.select(np.nonzero(keep)[0][order]), snr_r


def _err_factor(det: Detections) -> np.ndarray:
    return np.asarray(det.extra.get("err_factor", np.ones(len(det))), float)


def pixel_to_arcmin(geometry: FlatSkyGeometry, iy, ix):
    """Pixel coordinates → arcmin from the map corner (pixel centres at (i + ½)·res)."""
    ry, rx = (r / ARCMIN for r in geometry.res_yx)
    ny, nx = geometry.shape
    return (np.mod(iy, ny) + 0.5) * ry, (np.mod(ix, nx) + 0.5) * rx


def _radec(geometry: FlatSkyGeometry, iy, ix):
    wcs = geometry.wcs
    if wcs is None:
        return np.full(np.size(iy), np.nan), np.full(np.size(iy), np.nan)
    ny, nx = geometry.shape
    ra, dec = wcs.wcs_pix2world(np.mod(ix, nx), np.mod(iy, ny), 0)
    return np.asarray(ra, float), np.asarray(dec, float)


def position_table(geometry: FlatSkyGeometry, det: Detections, leading: dict | None = None):
    """astropy Table of detection positions: y, x (arcmin from the map corner), 0-based
    pixel coordinates and ra/dec (deg); ``leading`` columns come first."""
    from astropy import units as u
    from astropy.table import Table

    if getattr(geometry, "kernel_form", "cartesian") == "casimir":  # CAR: docs/sphere.md
        from .sphere_filter import car_positions

        y, x, ra, dec = car_positions(geometry, det.iy, det.ix)
    else:
        y, x = pixel_to_arcmin(geometry, det.iy, det.ix)
        ra, dec = _radec(geometry, det.iy, det.ix)
    t = Table()
    for name, col in (leading or {}).items():
        t[name] = col
    t["y"] = y * u.arcmin
    t["x"] = x * u.arcmin
    t["y_pix"] = det.iy
    t["x_pix"] = det.ix
    t["ra"] = ra * u.deg
    t["dec"] = dec * u.deg
    return t


def source_table(geometry: FlatSkyGeometry, det: Detections, channel: str, freq_ghz: float):
    """astropy Table of point sources with units (mJy, arcmin, deg)."""
    from astropy import units as u

    t = position_table(geometry, det, {"channel": np.array([channel] * len(det), dtype="U16"),
                                       "freq": np.full(len(det), float(freq_ghz)) * u.GHz})
    t["flux"] = det.amp * 1e3 * u.mJy
    t["flux_err"] = det.err * 1e3 * u.mJy
    t["snr"] = det.snr
    t.meta["COMMENT"] = ["matched-filter point sources; positions: arcmin from the map corner, "
                         "pixel centres at (i+0.5)*res; y_pix/x_pix are 0-based pixel coordinates"]
    return t
