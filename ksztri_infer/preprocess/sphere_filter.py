"""Isotropic matched filters, radial profiles, S/N maps and sub-pixel peaks on CAR maps.

``docs/sphere.md``, "Sources on the sphere". The flat filters (:mod:`.matched_filter`) are
isotropic — beam × profile × SED over the total power — so on the sphere they are per-ℓ
factors on the alms (``CarGeometry.filter_harm``) and everything about one object is a
function of the great-circle distance θ from it:

* an object of amplitude A and template F_ℓ (μK_CMB·sr per unit amplitude) adds the alms
  A F_ℓ Y*_ℓm(n̂₀), i.e. the map A b(θ) with b(θ) = Σ_ℓ (2ℓ+1)/(4π) F_ℓ P_ℓ(cos θ)
  (:class:`RadialProfile`, pixell ``harm2profile``: a Legendre synthesis, exact for the
  band-limited F_ℓ);
* the matched filter ψ_ν,ℓ = σ² Σ_ν' [N⁻¹_ℓ]_νν' F_ν',ℓ with σ⁻² = Σ_ℓ (2ℓ+1)/(4π) Fᵀ N⁻¹ F
  (:class:`SphereFilter`): the filtered map is A K(θ) at an object, with the unit response
  K(θ) = Σ_ℓ (2ℓ+1)/(4π) (ψᵀF)_ℓ P_ℓ(cos θ), K(0) = 1; its noise variance is σ²;
* positions are fractional CAR pixel coordinates (row ``y``, column ``x``; dec and RA are
  linear in them) refined by a Gauss–Newton fit of A K(θ) to the filtered pixels around
  each peak (:func:`refine_peaks`: exact in the noiseless limit, at any pixel size).

Pixel-space steps that need only a notion of "pixels within r" (deblending footprints,
exclusion discs, borders) use :func:`pixel_scale`: Δδ and Δα cos δ at the footprint's row
farthest from the equator (discs then hold at least the pixels within r).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..flatsky import ARCMIN
from .matched_filter import filter_weights, noise_weighted

__all__ = ["PixelScale", "pixel_scale", "RadialProfile", "SphereFilter", "pixel_radec", "radec_pixel",
           "angular_distance", "paint_profiles", "smooth_map", "binned_power_alm", "local_rms_sphere",
           "refine_peaks",
           "sidelobe_level_sphere", "car_positions"]


@dataclass(frozen=True)
class PixelScale:
    """``shape`` and ``res_yx`` (radians) of a CAR map for the pixel-disc helpers of the
    flat code (``disc_footprint``, ``dilate``, ``_valid_region``)."""

    shape: tuple
    res_yx: tuple


def pixel_scale(geometry) -> PixelScale:
    """Δδ and Δα·cos δ (radians) at the footprint's row nearest a pole (cos δ ≥ 0.05)."""
    dec, _ = geometry.dec_ra()
    cdelt = np.abs(np.asarray(geometry.wcs.wcs.cdelt, float)) * np.pi / 180.0
    cos = max(float(np.cos(np.deg2rad(np.max(np.abs(dec))))), 0.05)
    return PixelScale(tuple(geometry.shape), (float(cdelt[1]), float(cdelt[0]) * cos))


def pixel_radec(geometry, y, x):
    """(dec, RA) in radians of fractional pixel coordinates (row ``y``, column ``x``)."""
    w = geometry.wcs.wcs
    d2r = np.pi / 180.0
    dec = (w.crval[1] + (np.asarray(y, float) + 1 - w.crpix[1]) * w.cdelt[1]) * d2r
    ra = (w.crval[0] + (np.asarray(x, float) + 1 - w.crpix[0]) * w.cdelt[0]) * d2r
    return dec, ra


def radec_pixel(geometry, dec, ra):
    """Fractional pixel coordinates (y, x) of (dec, RA) in radians (RA taken within ±180°
    of the map's reference RA: the WCS is continuous, ``docs/sphere.md``, "Footprints")."""
    w = geometry.wcs.wcs
    r2d = 180.0 / np.pi
    ra_deg = np.asarray(ra, float) * r2d
    ra_deg = w.crval[0] + (ra_deg - w.crval[0] + 180.0) % 360.0 - 180.0
    y = (np.asarray(dec, float) * r2d - w.crval[1]) / w.cdelt[1] + w.crpix[1] - 1
    x = (ra_deg - w.crval[0]) / w.cdelt[0] + w.crpix[0] - 1
    return y, x


def angular_distance(dec1, ra1, dec2, ra2):
    """Great-circle distance (radians) by the haversine formula (broadcasting)."""
    s = np.sin(0.5 * (dec2 - dec1)) ** 2 + np.cos(dec1) * np.cos(dec2) * np.sin(0.5 * (ra2 - ra1)) ** 2
    return 2.0 * np.arcsin(np.sqrt(np.clip(s, 0.0, 1.0)))


@dataclass(frozen=True, eq=False)
class RadialProfile:
    """b(θ) = Σ_ℓ (2ℓ+1)/(4π) f_ℓ P_ℓ(cos θ) tabulated on θ = 0, step, … (radians);
    linear interpolation, 0 beyond the table."""

    theta: np.ndarray
    values: np.ndarray

    @classmethod
    def from_harm(cls, fl, rmax: float, step: float) -> RadialProfile:
        """The profile of the ℓ-indexed ``fl`` (ℓ = 0 … len − 1) to ``rmax`` (radians)."""
        from ..sphere.radial import harm2profile

        theta = np.arange(0.0, float(rmax) + 2 * step, float(step))
        return cls(theta, harm2profile(fl, theta))

    def __call__(self, t):
        return np.interp(t, self.theta, self.values, right=0.0)

    def slope_over_theta(self, t):
        """b′(θ)/θ (b″(0) at θ = 0), from the table's central differences."""
        d = np.gradient(self.values, self.theta)
        with np.errstate(invalid="ignore", divide="ignore"):
            q = np.where(self.theta > 0, d / np.where(self.theta > 0, self.theta, 1.0), 0.0)
        q[0] = 2 * q[1] - q[2] if q.size > 2 else 0.0
        return np.interp(t, self.theta, q, right=0.0)

    def extent(self, rel: float = 1e-4) -> float:
        """The largest θ of the table where |b| > rel·|b(0)| (radians)."""
        big = np.nonzero(np.abs(self.values) > rel * abs(self.values[0]))[0]
        return float(self.theta[big[-1] + 1 if big[-1] + 1 < self.theta.size else big[-1]])

    def half_width(self) -> float:
        """The first θ where b falls to half of b(0) (radians)."""
        below = np.nonzero(self.values < 0.5 * self.values[0])[0]
        return float(self.theta[below[0]] if below.size else self.theta[-1])


@dataclass(eq=False)
class SphereFilter:
    """Matched filter of ℓ-indexed templates ``F`` (n, nℓ) against the noise-plus-background
    ``N`` (n, n, nℓ) on the multipoles ``kept`` (nℓ,) — :class:`.matched_filter.MatchedFilter`
    with its per-mode arrays replaced by per-ℓ ones (module doc). After construction:
    ``psi`` (n, nℓ), ``sigma`` (amplitude units) and ``kernel_l`` = ψᵀF."""

    templates: np.ndarray
    noise: np.ndarray
    kept: np.ndarray
    regularisation: float = 1e-8
    noise_inv: np.ndarray | None = None

    def __post_init__(self):
        f = np.atleast_2d(np.asarray(self.templates, float))
        n, nl = f.shape
        nn = np.asarray(self.noise, float)
        if nn.shape != (n, n, nl):
            raise ValueError(f"templates {f.shape} / noise {nn.shape} do not fit {n} channel(s) of {nl} ℓ")
        kept, ninv_f, self.noise_inv = noise_weighted(f, nn, self.kept, self.regularisation, self.noise_inv)
        mult = (2.0 * np.arange(nl) + 1.0) / (4 * np.pi)
        inv_var = float(np.sum(mult * np.sum(f * ninv_f, axis=0)))
        self.sigma, self.psi = filter_weights(f, ninv_f, inv_var, "multipoles")
        self.kernel_l = np.sum(self.psi * f, axis=0)
        self.kept, self.templates, self.noise = kept, f, nn

    def filter_harm(self, geometry, harms) -> np.ndarray:
        """Σ_ν ψ_ν,ℓ a^ν_ℓm: the alms of the filtered map (amplitude units)."""
        out = np.zeros(geometry.hshape, complex)
        for p, h in zip(self.psi, harms):
            out += geometry.filter_harm(h, p)
        return out

    def kernel(self, rmax: float, step: float) -> RadialProfile:
        """The unit response K(θ) (K(0) = 1) to ``rmax`` radians."""
        return RadialProfile.from_harm(self.kernel_l, rmax, step)


def sidelobe_level_sphere(kernel: RadialProfile, radius: float) -> float:
    """Largest |K(θ)| beyond ``radius`` (radians) as a fraction of K(0), over the table."""
    far = kernel.theta > radius
    return float(np.max(np.abs(kernel.values[far])) / kernel.values[0]) if np.any(far) else 0.0


def paint_profiles(geometry, dec, ra, amps, profiles, ids=None, out=None, chunk: int = 4_000_000):
    """The map Σ_i amps_i · profiles[ids_i](θ_i(n̂)) on the CAR pixels (float64), each profile
    evaluated at the great-circle distance from its object out to its table's end.

    ``dec``, ``ra`` radians; ``profiles`` a :class:`RadialProfile` or a list (``ids`` picks
    one per object). Each object covers the pixel box that holds its disc (rows ±r/Δδ,
    columns ±r/(Δα cos δ)); objects are painted in chunks of about ``chunk`` box pixels
    (one ``bincount`` each). Columns wrap on a map spanning 360° of RA.
    """
    profiles = [profiles] if isinstance(profiles, RadialProfile) else list(profiles)
    ny, nx = geometry.shape
    out = np.zeros((ny, nx)) if out is None else out
    amps = np.atleast_1d(np.asarray(amps, float))
    if amps.size == 0:
        return out
    ids = np.zeros(amps.size, np.int64) if ids is None else np.asarray(ids, np.int64)
    dec, ra = np.atleast_1d(np.asarray(dec, float)), np.atleast_1d(np.asarray(ra, float))
    cy, cx = radec_pixel(geometry, dec, ra)
    rowdec, colra = pixel_radec(geometry, np.arange(ny), np.arange(nx))
    cdelt = np.abs(np.asarray(geometry.wcs.wcs.cdelt, float)) * np.pi / 180.0
    wrap = nx * cdelt[0] >= 2 * np.pi - 1e-9
    for p in np.unique(ids):
        sel = np.nonzero(ids == p)[0]
        prof = profiles[p]
        r = float(prof.theta[-1])
        hy = int(np.ceil(r / cdelt[1])) + 1
        cos = max(float(np.cos(min(np.max(np.abs(dec[sel])) + r, 0.5 * np.pi - 1e-3))), 1e-3)
        hx = min(int(np.ceil(r / (cdelt[0] * cos))) + 1, nx // 2)
        oy, ox = np.mgrid[-hy:hy + 1, -hx:hx + 1].reshape(2, -1)
        step = max(1, chunk // oy.size)
        for s0 in range(0, sel.size, step):
            i = sel[s0:s0 + step]
            py = np.rint(cy[i]).astype(np.int64)[:, None] + oy
            px = np.rint(cx[i]).astype(np.int64)[:, None] + ox
            px = np.mod(px, nx) if wrap else px
            ok = (py >= 0) & (py < ny) & (px >= 0) & (px < nx)
            pyc, pxc = np.clip(py, 0, ny - 1), np.clip(px, 0, nx - 1)
            t = angular_distance(dec[i][:, None], ra[i][:, None], rowdec[pyc], colra[pxc])
            val = np.where(ok & (t <= r), amps[i][:, None] * prof(t), 0.0)
            flat = np.bincount((pyc * nx + pxc).ravel(), weights=val.ravel(), minlength=ny * nx)
            out += flat.reshape(ny, nx)
    return out


def smooth_map(geometry, m, fwhm_arcmin: float):
    """``m`` convolved with a Gaussian of ``fwhm_arcmin`` in the local tangent plane of the
    CAR pixels: along the rows σ/Δδ, then along each group of rows (cos δ within 1 %)
    σ/(Δα cos δ) (scipy ``gaussian_filter1d``, the sky outside the footprint zero; RA wraps
    on a map spanning 360°). Exact to O(σ²) for σ ≪ 1 rad; what the local rms needs (a
    noise level over 30′), at no SHT: on the sphere a harmonic smoothing is an SHT pair."""
    from scipy.ndimage import gaussian_filter1d

    sig = fwhm_arcmin * ARCMIN / np.sqrt(8 * np.log(2))
    ny, nx = geometry.shape
    cdelt = np.abs(np.asarray(geometry.wcs.wcs.cdelt, float)) * np.pi / 180.0
    out = gaussian_filter1d(np.asarray(m, float), sig / cdelt[1], axis=0, mode="constant", truncate=4.0)
    cos = np.maximum(np.cos(pixel_radec(geometry, np.arange(ny), 0)[0]), 1e-3)
    group = np.floor(np.log(cos) / np.log(1.01)).astype(np.int64)
    mode = "wrap" if nx * cdelt[0] >= 2 * np.pi - 1e-9 else "constant"
    for gid in np.unique(group):
        rows = np.nonzero(group == gid)[0]
        sx = sig / (cdelt[0] * float(np.mean(cos[rows])))
        out[rows] = gaussian_filter1d(out[rows], sx, axis=1, mode=mode, truncate=4.0)
    return out


def binned_power_alm(geometry, ha, hb=None, bin_width: float | None = None, lmin: float = 0.0):
    """:func:`.noise_power.binned_power` of alms (the same bins lmin + k·Δℓ, Δℓ = 2 by
    default; the same multiplicity-weighted means and centres) from the per-ℓ sums, without
    the general binner's per-alm set-up: ``(centres, power)`` of the non-empty bins."""
    dl = 2.0 if bin_width is None else float(bin_width)
    if not np.isfinite(dl) or dl <= 0:
        raise ValueError(f"bin_width must be > 0, got {bin_width!r}")
    from ..sphere.radial import alm_cross_sum

    lmax = int(geometry.lmax)
    per_l = alm_cross_sum(ha, hb)
    ell = np.arange(lmax + 1, dtype=float)
    nmodes = 2 * ell + 1
    sel = ell >= lmin
    idx = np.floor((ell[sel] - lmin) / dl).astype(np.int64)
    counts = np.bincount(idx, weights=nmodes[sel])
    keep = counts > 0
    power = np.bincount(idx, weights=per_l[sel])[keep] / counts[keep]
    centres = np.bincount(idx, weights=(nmodes * ell)[sel])[keep] / counts[keep]
    return centres, power


def local_rms_sphere(geometry, fmap, exclude, scale_arcmin: float, valid=None):
    """Local rms sqrt(G∗(f² w) / G∗w) of a filtered CAR map (:func:`.peaks.local_rms` with
    the Gaussian smoothing on the sphere and the global rms pixel-area weighted)."""
    w = (~exclude).astype(float)
    if valid is not None:
        w *= valid
    if w.sum() < 16:
        raise ValueError("too few pixels to estimate the filtered-map noise")
    area = np.asarray(geometry.pixel_areas())
    f2w = fmap * fmap * w
    glob = np.sqrt(np.sum(area * f2w) / np.sum(area * w))
    var = smooth_map(geometry, f2w, scale_arcmin)
    den = smooth_map(geometry, w, scale_arcmin)
    good = den > 0.05
    np.divide(var, den, out=var, where=good)
    var[~good] = glob**2
    np.maximum(var, 1e-6 * glob**2, out=var)
    return np.sqrt(var, out=var)


def refine_peaks(geometry, fmap, kernel: RadialProfile, iy, ix, iters: int = 10):
    """Sub-pixel positions and amplitudes of peaks at pixels (iy, ix) of the filtered map:
    the Gauss–Newton least-squares fit of A·K(θ) (θ from the fitted centre) to the pixels
    of the (2h+1)² box around each peak (h = the kernel's half width in pixels, ≥ 1).

    Returns fractional pixel coordinates (y, x) and A. Steps are capped at half a pixel; a
    fit that leaves the peak's pixel by more than one pixel keeps the pixel centre and
    value. Vectorised over the peaks."""
    iy, ix = np.asarray(iy, np.int64), np.asarray(ix, np.int64)
    if iy.size == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    ny, nx = geometry.shape
    res = abs(float(geometry.wcs.wcs.cdelt[1])) * np.pi / 180.0
    h = max(1, int(round(kernel.half_width() / res)))
    oy, ox = np.mgrid[-h:h + 1, -h:h + 1].reshape(2, -1)
    py, px = iy[:, None] + oy, ix[:, None] + ox
    w = ((py >= 0) & (py < ny) & (px >= 0) & (px < nx)).astype(float)
    py, px = np.clip(py, 0, ny - 1), np.clip(px, 0, nx - 1)
    f = np.asarray(fmap)[py, px]
    pdec, pra = pixel_radec(geometry, py, px)
    d0, r0 = pixel_radec(geometry, iy.astype(float), ix.astype(float))
    a = np.asarray(fmap)[iy, ix].astype(float)
    for _ in range(iters):
        t = angular_distance(d0[:, None], r0[:, None], pdec, pra)
        k, g = kernel(t), kernel.slope_over_theta(t)
        cos0 = np.cos(d0)[:, None]
        eta, xi = pdec - d0[:, None], (pra - r0[:, None]) * cos0
        jac = np.stack([k, -a[:, None] * g * eta, -a[:, None] * g * xi], axis=-1) * w[..., None]
        resid = (f - a[:, None] * k) * w
        jtj = np.einsum("pni,pnj->pij", jac, jac) + 1e-12 * np.eye(3)
        step = np.linalg.solve(jtj, np.einsum("pni,pn->pi", jac, resid)[..., None])[..., 0]
        cap = np.maximum(np.hypot(step[:, 1], step[:, 2]) / (0.5 * res), 1.0)
        a = a + step[:, 0]
        d0 = d0 + step[:, 1] / cap
        r0 = r0 + step[:, 2] / cap / np.cos(d0)
    y, x = radec_pixel(geometry, d0, r0)
    bad = ~(np.isfinite(y) & np.isfinite(x) & np.isfinite(a)) | (np.abs(y - iy) > 1) | (np.abs(x - ix) > 1)
    y = np.where(bad, iy, y)
    x = np.where(bad, ix, x)
    a = np.where(bad, np.asarray(fmap)[iy, ix], a)
    return y, x, a


def car_positions(geometry, y, x):
    """Catalogue positions of CAR detections: (y, x) in arcmin along the pixel axes from
    the map corner (pixel centres at (i + ½)·res, as on the flat grid), and (RA in
    [0°, 360°), dec) in degrees of the fractional pixel coordinates."""
    cdelt = np.abs(np.asarray(geometry.wcs.wcs.cdelt, float)) * 60.0
    dec, ra = pixel_radec(geometry, y, x)
    ya, xa = (np.asarray(y, float) + 0.5) * cdelt[1], (np.asarray(x, float) + 0.5) * cdelt[0]
    return ya, xa, np.mod(np.rad2deg(ra), 360.0), np.rad2deg(dec)
