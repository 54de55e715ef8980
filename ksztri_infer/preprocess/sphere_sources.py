"""Point sources and tSZ clusters on CAR maps: search, models, holes (``docs/sphere.md``,
"Sources on the sphere").

The flat procedure of :mod:`.sources` and :mod:`.clusters` with the sphere's tools
(:mod:`.sphere_filter`): per-ℓ matched filters applied to the alms, the noise-plus-
background a per-ℓ pseudo-spectrum divided by w₂ = Σ a_i/(4π) over the footprint
(``CarGeometry.wn``), the filtered map synthesised on the CAR pixels, S/N from its local
rms (Gaussian smoothing on the sphere), local maxima in pixel space, sub-pixel positions
and amplitudes from the fit of the unit response K(θ), joint amplitudes of neighbours
(K at their great-circle separations), the one-step CLEAN of sidelobes, two noise passes.

Models are painted in pixel space: a source of flux S is S·u_ν·b(θ) with b(θ) the
band-limited beam Σ_ℓ (2ℓ+1)/(4π) B_ℓ P_ℓ(cos θ) at the great-circle distance θ — exactly
the map of its harmonic model (the alms S u B_ℓ Y*_ℓm(n̂₀)), out to where |b| has fallen
below 10⁻⁴ b(0) (at most 10 FWHM); a cluster likewise with the GNFW × beam profile of its
θ500, out to 6 θ500 + 5 FWHM. No SHT is needed to subtract them, and the pixels of a
map minus its models are analysed by the same ``map2harm`` as the data.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ..flatsky import ARCMIN, gaussian_beam
from ..profiles import gnfw_fourier_profile
from ..seds import T_CMB, tsz_sed
from .noise_power import noise_cls
from .peaks import disc_footprint, find_peaks, joint_solve
from .sources import Detections, FilterSettings, _valid_region, snr_map
from .sphere_filter import (
    RadialProfile,
    SphereFilter,
    angular_distance,
    binned_power_alm,
    local_rms_sphere,
    paint_profiles,
    pixel_radec,
    pixel_scale,
    refine_peaks,
    sidelobe_level_sphere,
)

__all__ = ["CarSearch", "car_search", "find_point_sources_car", "point_source_model_map",
           "find_clusters_car", "cluster_model_maps", "hole_centres_car", "cap_weight"]


@dataclass(frozen=True, eq=False)
class CarSearch:
    """What every search on one CAR geometry shares: the ``geometry`` (alms to the filter's
    band-limit), its :class:`~.sphere_filter.PixelScale` ``scale``, the filter ``settings``,
    the analysis ``window`` W the maps are multiplied by before every ``map2harm``, the
    ``valid`` pixels for detections (W ≥ ``filter.mask_min``, less the border), ``w2`` =
    Σ a_i W_i²/(4π), the multipoles ``kept`` (lmin ≤ ℓ ≤ lmax) and the profile tables' θ
    ``step`` (1/64 pixel)."""

    geometry: object
    scale: object
    settings: FilterSettings
    window: np.ndarray
    valid: np.ndarray
    w2: float
    kept: np.ndarray
    step: float

    def harm(self, m) -> np.ndarray:
        """The alms of the windowed map W·m."""
        return self.geometry.map2harm(self.window * m, overwrite=True)

    @property
    def ell(self) -> np.ndarray:
        return np.arange(self.geometry.lmax + 1, dtype=float)

    def noise(self, harms, lmin: float = 0.0) -> np.ndarray:
        """(n, n, nℓ) smoothed power of the alms ``harms`` / w₂ (:func:`.noise_power.noise_cls`)."""
        s, nl = self.settings, self.geometry.lmax + 1
        cls = noise_cls(self.geometry, harms, s.smooth_window, s.bin_width, lmin, binned_power_alm)
        return cls[..., :nl] / self.w2

    def beam(self, fwhm_arcmin: float) -> np.ndarray:
        return gaussian_beam(fwhm_arcmin, self.geometry.lmax)

    def profile(self, fl, rmax: float) -> RadialProfile:
        return RadialProfile.from_harm(fl, rmax, self.step)

    def rms(self, fmap, exclude, scale_arcmin, valid):
        return local_rms_sphere(self.geometry, fmap, exclude, scale_arcmin, valid)


def car_search(geometry, settings: FilterSettings, window, mask_min: float = 0.5) -> CarSearch:
    """The :class:`CarSearch` of ``geometry`` and the analysis ``window`` (values in [0, 1]):
    on CAR maps ``periodic`` does not apply (the border of ``edge_arcmin`` is always
    dropped) and ``fourier_mask`` is refused (a map operation on the sphere, not a set of
    alms: ``CarGeometry.fourier_mask``)."""
    if settings.fourier_mask is not None:
        raise ValueError("config key filter.fourier_mask: not available on CAR maps (on the sphere the "
                         "Fourier-mode mask is a map operation, no set of alms); set it to null")
    s = replace(settings, periodic=False)
    scale = pixel_scale(geometry)
    lmax = geometry.lmax if s.lmax is None else s.lmax
    ell = np.arange(geometry.lmax + 1, dtype=float)
    kept = (ell >= s.lmin) & (ell <= lmax)
    window = np.asarray(window, float)
    w2 = geometry.wn(window, 2)
    res = abs(float(geometry.wcs.wcs.cdelt[1])) * np.pi / 180.0
    valid = _valid_region(scale, s, window >= mask_min)
    return CarSearch(geometry, scale, s, window, valid, w2, kept, res / 64.0)


def _beam_profile(search: CarSearch, fwhm_arcmin: float) -> RadialProfile:
    """The band-limited beam b(θ) to where it has fallen below 10⁻⁴ b(0) (≤ 10 FWHM)."""
    res = search.step * 64
    p = search.profile(search.beam(fwhm_arcmin), max(10 * fwhm_arcmin * ARCMIN, 10 * res))
    return RadialProfile(p.theta[p.theta <= p.extent()], p.values[p.theta <= p.extent()])


def _kernel(search: CarSearch, mf: SphereFilter, fwhm_arcmin: float) -> RadialProfile:
    res = search.step * 64
    return mf.kernel(max(20 * fwhm_arcmin * ARCMIN, 20 * res), search.step)


def _positions(search: CarSearch, det: Detections):
    return pixel_radec(search.geometry, det.iy, det.ix)


def _detect(search: CarSearch, mf, fmap, kernel, threshold, deblend, joint=None):
    """S/N map, peaks, sub-pixel fit and (optionally joint) amplitudes: ``(Detections,
    snr)``. The filtered map of W·m is W A K(θ) at an object (W smooth on the kernel's
    scale), so amplitudes and noise are divided by W at the peak; ``extra["field"]`` is the
    fitted peak value of the filtered field (before the joint fit) and ``extra["window"]``
    that W."""
    s = search.settings
    snr, rms = snr_map(search.scale, mf, fmap, threshold, s, 2 * deblend, search.valid, local=search.rms)
    iy, ix = find_peaks(snr, threshold, disc_footprint(search.scale, deblend), search.valid, periodic=False)
    wpk = search.window[iy, ix]
    noise = rms[iy, ix] / wpk
    y, x, val = refine_peaks(search.geometry, fmap, kernel, iy, ix)
    b, fac = (val, np.ones(val.size))
    if joint and iy.size > 1:
        b, fac = _joint(search, kernel, y, x, val, joint * ARCMIN)
    amp = b / wpk
    det = Detections(y, x, amp, noise * fac, amp / noise,
                     {"peak_snr": snr[iy, ix], "err_factor": fac, "field": val, "window": wpk})
    return det, snr


def _joint(search: CarSearch, kernel: RadialProfile, y, x, f, radius: float):
    """Joint amplitudes A = K⁻¹ f of objects closer than ``radius`` (radians) with K the unit
    response at their great-circle separations (:func:`.peaks.joint_solve`)."""
    dec, ra = pixel_radec(search.geometry, y, x)
    vec = np.column_stack([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)])
    pairs = cKDTree(vec).query_pairs(2 * np.sin(0.5 * radius), output_type="ndarray")
    if pairs.size == 0:
        return np.asarray(f, float).copy(), np.ones(np.size(f))
    t = angular_distance(dec[pairs[:, 0]], ra[pairs[:, 0]], dec[pairs[:, 1]], ra[pairs[:, 1]])
    return joint_solve(np.asarray(f, float), pairs, kernel(t) / kernel.values[0])


def _clean_sidelobes(search: CarSearch, mf, kernel, det, snr, fmap, threshold, deblend, joint):
    """The one-step CLEAN of :func:`.sources._clean_sidelobes` on the sphere: the filtered
    models of the bright sources are A·K(θ) painted in pixel space (the filter is linear)."""
    eps = sidelobe_level_sphere(kernel, deblend * ARCMIN)
    bright = det.snr > threshold / max(2 * eps, 1e-12)
    if not np.any(bright):
        return det, snr
    b = det.select(bright)
    bdec, bra = _positions(search, b)
    bw = b.amp * b.extra["window"]
    resid = fmap - paint_profiles(search.geometry, bdec, bra, bw, kernel)
    faint, snr_r = _detect(search, mf, resid, kernel, threshold, deblend)
    if len(faint):
        fdec, fra = _positions(search, faint)
        t = angular_distance(fdec[:, None], fra[:, None], bdec[None], bra[None])
        near = np.any(t < deblend * ARCMIN, axis=1)
        faint = faint.select(~near)
        fdec, fra, t = fdec[~near], fra[~near], t[~near]
        field_f = faint.extra["field"] + (kernel(t) * bw[None]).sum(axis=1)
    else:
        field_f = np.zeros(0)
    iy, ix = np.concatenate([b.iy, faint.iy]), np.concatenate([b.ix, faint.ix])
    field = np.concatenate([b.extra["field"], field_f])
    wpk = np.concatenate([b.extra["window"], faint.extra["window"]])
    bj, fac = _joint(search, kernel, iy, ix, field, joint * ARCMIN)
    amp = bj / wpk
    raw = np.concatenate([b.err / np.maximum(b.extra["err_factor"], 1.0), faint.err])
    keep = amp / raw > threshold
    out = Detections(iy, ix, amp, raw * fac, amp / raw,
                     {"peak_snr": np.concatenate([b.extra["peak_snr"], faint.extra["peak_snr"]]),
                      "err_factor": fac, "field": field, "window": wpk})
    order = np.argsort(-out.snr[keep], kind="stable")
    return out.select(np.nonzero(keep)[0][order]), snr_r


def point_source_model_map(search: CarSearch, det: Detections, fwhm_arcmin: float, u: float, out=None):
    """Σ_i S_i u b(θ_i) (μK_CMB) of detections with flux ``amp`` in Jy (module doc)."""
    dec, ra = _positions(search, det)
    return paint_profiles(search.geometry, dec, ra, det.amp * u, _beam_profile(search, fwhm_arcmin), out=out)


def find_point_sources_car(search: CarSearch, coadd: np.ndarray, harm: np.ndarray, fwhm_arcmin: float,
                           u: float, threshold: float = 4.0, deblend_arcmin: float | None = None):
    """Point sources in one channel's coadd (map ``coadd`` μK and its alms ``harm``):
    :func:`.sources.find_point_sources` on the sphere. Returns ``(Detections, snr, filter)``
    with ``amp``/``err`` in Jy."""
    g, s = search.geometry, search.settings
    deblend = fwhm_arcmin if deblend_arcmin is None else float(deblend_arcmin)
    template = (search.beam(fwhm_arcmin) * u)[None]
    current = harm
    det = snr = mf = None
    n_pass = max(1, s.passes)
    for k in range(n_pass):
        mf = SphereFilter(template, search.noise([current]), search.kept)
        current = None  # only its power was needed: one alm array fewer in memory
        kernel = _kernel(search, mf, fwhm_arcmin)
        fmap = np.asarray(g.harm2map(mf.filter_harm(g, [harm])))
        det, snr = _detect(search, mf, fmap, kernel, threshold, deblend, 3 * fwhm_arcmin)
        det, snr = _clean_sidelobes(search, mf, kernel, det, snr, fmap, threshold, deblend, 3 * fwhm_arcmin)
        if k + 1 < n_pass:  # the map minus this pass's models feeds the next noise estimate
            current = search.harm(coadd - point_source_model_map(search, det, fwhm_arcmin, u))
    return det, snr, mf


def cluster_templates_car(search: CarSearch, freqs_ghz, beams, theta500_arcmin: float) -> np.ndarray:
    """Templates F_ν,ℓ (μK_CMB·sr per sr of Y) for one θ500: (n_channels, nℓ)."""
    prof = gnfw_fourier_profile(search.ell * theta500_arcmin * ARCMIN)
    sed = T_CMB * 1e6 * tsz_sed(np.asarray(freqs_ghz, float))
    return np.stack([c * prof * b for c, b in zip(sed, beams)])


def _size_filters(search: CarSearch, harms, temps, current):
    noise = search.noise(current, search.settings.lmin)
    ninv = None
    if len(harms) > 1:
        from .matched_filter import inverse_noise

        ninv = inverse_noise(noise, search.kept)
    return [SphereFilter(f, noise, search.kept, noise_inv=ninv) for f in temps]


def find_clusters_car(search: CarSearch, maps, freqs_ghz, fwhms_arcmin, theta500_arcmin,
                      threshold: float = 5.0, deblend_arcmin: float = 3.0):
    """tSZ clusters in the channels' coadd maps ``maps`` (μK, point sources subtracted):
    :func:`.clusters.find_clusters` on the sphere. Returns ``(Detections, best snr)``;
    ``amp`` = Y in sr, ``extra`` holds ``theta500`` (arcmin) and ``size_index``."""
    g, s = search.geometry, search.settings
    thetas = np.atleast_1d(np.asarray(theta500_arcmin, float))
    beams = [search.beam(f) for f in fwhms_arcmin]
    temps = [cluster_templates_car(search, freqs_ghz, beams, t) for t in thetas]
    harms = [search.harm(m) for m in maps]
    current, det, best = harms, None, None
    for p in range(max(1, s.passes)):
        filters = _size_filters(search, harms, temps, current)
        current = None  # only its power was needed: fewer alm arrays in memory
        best = which = best_rms = None
        fmaps = []
        for j, (t, mf) in enumerate(zip(thetas, filters)):
            fm = np.asarray(g.harm2map(mf.filter_harm(g, harms)))
            snr, rms = snr_map(search.scale, mf, fm, threshold, s, max(2 * deblend_arcmin, 2 * t),
                               search.valid, local=search.rms)
            fmaps.append(fm)
            if best is None:
                best, which, best_rms = snr, np.zeros(snr.shape, np.int64), rms
            else:
                up = snr > best
                best, best_rms = np.where(up, snr, best), np.where(up, rms, best_rms)
                which[up] = j
        iy, ix = find_peaks(best, threshold, disc_footprint(search.scale, deblend_arcmin), search.valid,
                            periodic=False)
        k = which[iy, ix]
        y, x, amp = (np.empty(iy.size) for _ in range(3))
        for j in np.unique(k):
            sel = k == j
            kern = filters[j].kernel(6 * thetas[j] * ARCMIN + 10 * max(fwhms_arcmin) * ARCMIN, search.step)
            y[sel], x[sel], amp[sel] = refine_peaks(g, fmaps[j], kern, iy[sel], ix[sel])
        wpk = search.window[iy, ix]
        amp, err = amp / wpk, best_rms[iy, ix] / wpk
        det = Detections(y, x, amp, err, amp / err,
                         {"theta500": thetas[k], "size_index": k, "peak_snr": best[iy, ix]})
        del fmaps
        if p + 1 < max(1, s.passes):
            models = cluster_model_maps(search, det, freqs_ghz, fwhms_arcmin)
            current = [search.harm(m - mod) for m, mod in zip(maps, models)]
    return det, best


def cluster_model_maps(search: CarSearch, det: Detections, freqs_ghz, fwhms_arcmin) -> list:
    """Beam-convolved tSZ models (μK_CMB) of detections (Y in sr), one map per channel:
    Y · T_CMB f(ν) · Σ_ℓ (2ℓ+1)/(4π) u(ℓθ500) B_ν,ℓ P_ℓ(cos θ) to 6 θ500 + 5 FWHM."""
    out = [np.zeros(search.geometry.shape) for _ in freqs_ghz]
    if len(det) == 0:
        return out
    theta = np.asarray(det.extra["theta500"], float)
    sizes, ids = np.unique(theta, return_inverse=True)
    dec, ra = _positions(search, det)
    for o, nu, fwhm in zip(out, freqs_ghz, fwhms_arcmin):
        sed = T_CMB * 1e6 * float(tsz_sed(float(nu)))
        b = search.beam(fwhm)
        profs = [search.profile(gnfw_fourier_profile(search.ell * t * ARCMIN) * b,
                                (6 * t + 5 * fwhm) * ARCMIN) for t in sizes]
        paint_profiles(search.geometry, dec, ra, det.amp * sed, profs, ids, out=o)
    return out


def cap_weight(geometry, dec, ra, radius_arcmin: float, apod_arcmin: float) -> np.ndarray:
    """Apodized spherical-cap holes: 0 where the great-circle distance θ to the nearest centre
    is ≤ ``radius``, ½(1 − cos(π (θ − r)/apod)) up to r + apod, 1 beyond (the flat
    :func:`.inpaint.hole_weight` with the exact distance on the sphere)."""
    if not np.isfinite(radius_arcmin) or radius_arcmin <= 0:
        raise ValueError(f"hole radius_arcmin must be > 0, got {radius_arcmin!r}")
    if not np.isfinite(apod_arcmin) or apod_arcmin < 0:
        raise ValueError(f"hole apod_arcmin must be ≥ 0, got {apod_arcmin!r}")
    r, a = radius_arcmin * ARCMIN, apod_arcmin * ARCMIN
    dec, ra = np.atleast_1d(np.asarray(dec, float)), np.atleast_1d(np.asarray(ra, float))
    if dec.size == 0:
        return np.ones(geometry.shape)
    reach = r + a + 1e-12
    # distance to the nearest centre: the maximum of (reach − θ)₊ painted per hole
    ny, nx = geometry.shape
    step = abs(float(geometry.wcs.wcs.cdelt[1])) * np.pi / 180.0 / 64
    t = np.arange(0.0, reach + 2 * step, step)
    prof = RadialProfile(t, reach - t)
    close = _max_paint(geometry, dec, ra, prof)
    theta = reach - close
    if a == 0:
        return (theta > r).astype(float)
    x = np.clip((theta - r) / a, 0.0, 1.0)
    return np.where(theta <= r, 0.0, 0.5 * (1 - np.cos(np.pi * x)))


def _max_paint(geometry, dec, ra, prof: RadialProfile) -> np.ndarray:
    """max_i prof(θ_i) over the objects (≥ 0; 0 beyond every table): ``paint_profiles``
    one object at a time into a running maximum (holes are few)."""
    out = np.zeros(geometry.shape)
    for d, r in zip(dec, ra):
        np.maximum(out, paint_profiles(geometry, [d], [r], [1.0], prof), out=out)
    return out


def hole_centres_car(h, search: CarSearch, point_sources: dict, clusters):
    """Hole centres on CAR maps (fractional pixels rounded to the nearest pixel, as on the
    flat grid; merged when closer than the radius on the sphere) and their cap weight
    (``None`` when ``h.enabled`` is off): :func:`.holes.hole_centres` on the sphere."""
    from .holes import hole_selection

    if not h.enabled:
        return np.zeros(0), np.zeros(0), None
    iy, ix = hole_selection(h, point_sources, clusters)
    iy, ix = np.rint(iy), np.rint(ix)
    dec, ra = pixel_radec(search.geometry, iy, ix)
    keep = []
    for i in range(iy.size):  # keep the first of centres closer than the radius (few holes)
        if all(angular_distance(dec[i], ra[i], dec[j], ra[j]) > h.radius_arcmin * ARCMIN for j in keep):
            keep.append(i)
    iy, ix = iy[keep].astype(float), ix[keep].astype(float)
    return iy, ix, cap_weight(search.geometry, dec[keep], ra[keep], h.radius_arcmin, h.apod_arcmin)

