"""Pixel-level tools of the simulator on the sphere (``docs/sphere.md``, "Simulator on the sphere").

What the curved-sky simulator (``ksztri_infer.sky.sphere_draw``) needs beyond the harmonic
backend: the CAR pixel axes of a map, uniform random positions on its footprint, the
exact harmonic transform of weighted deltas at pixel centres, lensing by remapping on the
sphere, and the apodized analysis mask (footprint edges, discs, a Galactic cut).

Conventions: angles in radians unless a name says ``_deg`` / ``_arcmin``; (dec, ra) in the
map's equatorial frame (ICRS); alms complex128 in healpy ordering for band-limit ``lmax``,
a_ℓm = ∫ Y*_ℓm T dΩ. SHT threads: env ``KSZTRI_SHT_THREADS`` (default all cores).
Imports numpy, pixell, ducc0, astropy and the backend's thread count only (the backend's
layering rule).
"""

from __future__ import annotations

import warnings

import numpy as np

from .quadrature import sht_threads

__all__ = ["car_axes", "footprint_box", "uniform_points", "pix_to_radec", "pixel_index",
           "ring_weights", "pixel_delta_alm",
           "lens_map", "analysis_mask", "galactic_latitude", "ARCMIN"]

ARCMIN = np.pi / 180 / 60
#: relative accuracy of the non-uniform SHT of the lensing remap: far below any modelling
#: error, and ~25% cheaper than 1e-10
EPSILON = 1e-8


def car_axes(shape, wcs):
    """(dec, ra) of the CAR map's row and column centres (radians, 1D; a CAR map is
    separable: row ``i`` has one dec, column ``j`` one ra)."""
    from pixell import enmap

    dec, ra = enmap.posaxes(shape[-2:], wcs)
    return np.asarray(dec, float), np.asarray(ra, float)


def footprint_box(shape, wcs) -> dict:
    """The region the map's pixels cover: ``dec_lo`` < ``dec_hi`` (pixel edges, clipped to
    ±π/2), ``ra_first`` (the left edge of column 0), ``dra`` (signed column step, rad),
    ``ddec`` (signed row step), ``dec0`` / ``ra0`` (centre of pixel (0, 0)), ``width``
    (|dra| n_x ≤ 2π), ``full_ra`` (the columns go once round the sphere) and ``area_sr``
    = width (sin dec_hi − sin dec_lo)."""
    dec, ra = car_axes(shape, wcs)
    ny, nx = shape[-2:]
    ddec = float(dec[1] - dec[0]) if ny > 1 else float(np.deg2rad(wcs.wcs.cdelt[1]))
    dra = float(np.deg2rad(wcs.wcs.cdelt[0]))
    edges = np.clip([dec[0] - ddec / 2, dec[-1] + ddec / 2], -np.pi / 2, np.pi / 2)
    lo, hi = float(edges.min()), float(edges.max())
    width = abs(dra) * nx
    full = bool(abs(width - 2 * np.pi) < 1e-6 * 2 * np.pi)
    return {"dec_lo": lo, "dec_hi": hi, "ddec": ddec, "dra": dra, "dec0": float(dec[0]),
            "ra0": float(ra[0]), "ra_first": float(ra[0] - dra / 2), "width": width,
            "full_ra": full, "area_sr": width * (np.sin(hi) - np.sin(lo))}


def uniform_points(shape, wcs, n: int, rng: np.random.Generator):
    """``n`` positions uniform on the sphere within the map's footprint (area-weighted:
    sin dec uniform). Returns ``(ypix, xpix, dec, ra)``: continuous pixel coordinates
    (pixel centres at integers) and radians. Draw order: sin dec, then ra."""
    b = footprint_box(shape, wcs)
    sdec = rng.uniform(np.sin(b["dec_lo"]), np.sin(b["dec_hi"]), n)
    dec = np.arcsin(sdec)
    xpix = rng.uniform(-0.5, shape[-1] - 0.5, n)
    ra = b["ra0"] + b["dra"] * xpix
    ypix = (dec - b["dec0"]) / b["ddec"]
    return ypix, xpix, dec, ra


def pix_to_radec(shape, wcs, ypix, xpix):
    """(dec, ra) in radians of continuous CAR pixel coordinates (linear on a CAR map)."""
    b = footprint_box(shape, wcs)
    return (b["dec0"] + b["ddec"] * np.asarray(ypix, float),
            b["ra0"] + b["dra"] * np.asarray(xpix, float))


def pixel_index(shape, ypix, xpix) -> np.ndarray:
    """Row-major index of the pixel holding continuous coordinates (ypix, xpix)."""
    ny, nx = shape[-2:]
    iy = np.clip(np.rint(ypix).astype(np.int64), 0, ny - 1)
    ix = np.clip(np.rint(xpix).astype(np.int64), 0, nx - 1)
    return iy * nx + ix


def ring_weights(shape, wcs) -> np.ndarray:
    """Per-pixel area of each ring (sr), in ducc's ring order (north first) for pixell's
    ``map2alm(method="cyl", weights=…)``."""
    from pixell import enmap

    w = np.asarray(enmap.pixsizemap(shape[-2:], wcs, broadcastable=False))[:, 0]
    return w[::-1] if wcs.wcs.cdelt[1] > 0 else w


def pixel_delta_alm(shape, wcs, pix, weights, lmax: int) -> np.ndarray:
    """a_ℓm = Σ_i w_i Y*_ℓm(n̂_p(i)): weighted deltas at the centres of pixels ``pix``
    (row-major indices), exactly, on any footprint (full sky included).

    The map w_i / a_p (a_p the pixel area) is transformed with the pixel-area quadrature
    Σ_p a_p Y*_ℓm(n̂_p) T_p (pixell ``map2alm`` ``cyl`` with :func:`ring_weights`): no
    pixel window; positions snapped to the pixel centre (≤ half a pixel, as on the flat
    grid). Cost: one SHT over the footprint's rings. Returns (nalm,) complex128.
    """
    from pixell import curvedsky, enmap

    ny, nx = shape[-2:]
    w = np.asarray(weights, dtype=np.float64)
    if w.size == 0:
        return np.zeros((lmax + 1) * (lmax + 2) // 2, np.complex128)
    m = np.bincount(np.asarray(pix, np.int64), weights=w, minlength=ny * nx).reshape(ny, nx)
    m /= np.asarray(enmap.pixsizemap((ny, nx), wcs, broadcastable=False))
    return curvedsky.map2alm(enmap.ndmap(m, wcs), lmax=int(lmax), spin=0, method="cyl",
                             weights=ring_weights((ny, nx), wcs), nthread=sht_threads())


def lens_map(shape, wcs, t_alm: np.ndarray, phi_alm: np.ndarray) -> np.ndarray:
    """The lensed map T(n̂) = T̃(n̂ + ∇φ(n̂)) on the CAR pixels (μK, (ny, nx) float64).

    pixell ``lensing.lens_map_curved`` (method ``pixell``, geodesic): ∇φ by an SHT of φ's
    alms, each pixel's source position by moving along the great circle of ∇φ by |∇φ|
    (parallel transport), and T̃ evaluated there by a non-uniform SHT of its alms
    (accuracy :data:`EPSILON`, no interpolation): exact for the band-limited T̃.
    """
    from pixell import lensing

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pixell's notice that its default method will change
        out = lensing.lens_map_curved((1,) + tuple(shape[-2:]), wcs, np.asarray(phi_alm, complex),
                                      np.asarray(t_alm, complex)[None], spin=[0], output="l",
                                      geodesic=True, epsilon=EPSILON)
    return np.asarray(out[0], dtype=np.float64).reshape(shape[-2:])


def galactic_latitude(dec, ra) -> np.ndarray:
    """Galactic latitude b (radians) of equatorial (ICRS) positions, by the dot product with
    the north Galactic pole (its ICRS direction from astropy): sin b = n̂ · n̂_NGP."""
    from astropy import units as u
    from astropy.coordinates import SkyCoord

    pole = SkyCoord(l=0 * u.deg, b=90 * u.deg, frame="galactic").icrs
    pd, pr = pole.dec.rad, pole.ra.rad
    s = np.sin(dec) * np.sin(pd) + np.cos(dec) * np.cos(pd) * np.cos(ra - pr)
    return np.arcsin(np.clip(s, -1.0, 1.0))


def _edge_distance(box: dict, dec: np.ndarray, nx: int) -> np.ndarray:
    """Great-circle distance (rad) of the pixel centres of rows at ``dec`` to the footprint's
    boundary (dec edges unless at a pole, RA edges unless the map goes round the sphere);
    +inf when the footprint has no boundary. Near the corners it is the distance to the
    nearer edge's great circle (≤ the true distance: the mask is conservative there)."""
    d = np.full((dec.size, nx), np.inf)
    if box["dec_lo"] > -np.pi / 2 + 1e-12:
        d = np.minimum(d, (dec - box["dec_lo"])[:, None])
    if box["dec_hi"] < np.pi / 2 - 1e-12:
        d = np.minimum(d, (box["dec_hi"] - dec)[:, None])
    if not box["full_ra"]:
        dx = (np.arange(nx) + 0.5) * abs(box["dra"])  # RA offset from either side
        off = np.minimum(dx, box["width"] - dx)
        cross = np.arcsin(np.cos(dec)[:, None] * np.sin(np.minimum(off, np.pi / 2))[None, :])
        d = np.minimum(d, cross)
    return d


def analysis_mask(shape, wcs, apod_arcmin: float, edge_arcmin: float = 0.0, holes=(),
                  galactic_cut_deg: float | None = None, block_rows: int = 256) -> np.ndarray:
    """The apodized analysis mask on the CAR pixels (float64, in [0, 1]).

    Kept: pixels farther than ``edge_arcmin`` from the footprint boundary, outside the
    discs ``holes`` ((dec, ra, radius) in radians) and, with ``galactic_cut_deg``, at
    Galactic |b| ≥ the cut. With d the great-circle distance (arcmin) to the nearest
    removed region, the mask is the cosine taper ½(1 − cos(π d / apod)) for d < apod and
    1 beyond (as the flat ``flatsky.masks.apodize``, with distances on the sphere).
    Computed in blocks of ``block_rows`` rows (memory: a few blocks, not a few maps).
    """
    box = footprint_box(shape, wcs)
    dec, ra = car_axes(shape, wcs)
    out = np.empty(shape[-2:])
    for i0 in range(0, shape[-2], block_rows):
        rows = dec[i0:i0 + block_rows]
        d = _edge_distance(box, rows, shape[-1]) / ARCMIN - edge_arcmin
        dd, rr = np.meshgrid(rows, ra, indexing="ij")
        for hdec, hra, r in holes:
            cosang = np.sin(dd) * np.sin(hdec) + np.cos(dd) * np.cos(hdec) * np.cos(rr - hra)
            d = np.minimum(d, (np.arccos(np.clip(cosang, -1, 1)) - r) / ARCMIN)
        if galactic_cut_deg is not None:
            b = galactic_latitude(dd, rr)
            d = np.minimum(d, (np.abs(b) - np.deg2rad(galactic_cut_deg)) / ARCMIN)
        if apod_arcmin <= 0:
            out[i0:i0 + block_rows] = d > 0
        else:
            x = np.clip(d / apod_arcmin, 0.0, 1.0)
            out[i0:i0 + block_rows] = np.where(d > 0, 0.5 * (1 - np.cos(np.pi * x)), 0.0)
    return out
