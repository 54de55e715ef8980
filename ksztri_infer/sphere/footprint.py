"""CAR footprints as slices of pixell's full-sky Fejer-1 grid (``docs/sphere.md``, "Backend").

Every footprint — the full sky, or a band of declination and right ascension — is a
contiguous block of rows and columns of ``enmap.fullsky_geometry(res, variant="fejer1")``
at its resolution, so that maps of one footprint at any resolution are slices of the same
sky (Fejer-1 row edges lie on multiples of the pixel side from the poles, column centres
on multiples of it from RA 0). Why Fejer-1 rather than pixell's Clenshaw–Curtis
("CC") variant: no degenerate rows at the poles (every pixel a proper cell whose area is
Δα (sin δ₊ − sin δ₋)), ducc0's exact full-sky quadrature (``analysis_2d``, band-limit
ny − 1), and it is the layout of ACT DR6 and Simons Observatory maps.

Right ascension may wrap through 0°: ``ra_range_deg = [a0, a1]`` with a1 < a0 (e.g.
[350, 10]) is the interval from a0 eastwards through 360° to a1. The WCS stays continuous
(its RA simply runs on past ±180°, e.g. from −10° to 10° or from 170° to 190°): the
columns are consecutive columns of the full-sky lattice, possibly beyond its index range,
and pixell's transforms treat each ring as periodic. Declinations and RAs are pixel
*centres* selected inside the closed ranges (degrees).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rows_per_pi", "fullsky", "footprint_geometry", "footprint_of", "is_fullsky", "pixel_centres"]

_TOL = 1e-9


def rows_per_pi(res_arcmin: float) -> int:
    """N = 180·60/res rows of the full-sky grid; ValueError unless res divides 180° evenly."""
    res = float(res_arcmin)
    if not np.isfinite(res) or res <= 0:
        raise ValueError(f"res_arcmin must be positive and finite, got {res_arcmin!r}")
    n = 10800.0 / res
    if abs(n - round(n)) > 1e-6 * n or round(n) < 2:
        raise ValueError(f"res_arcmin = {res_arcmin!r} must divide 180° into a whole number of rows "
                         f"(10800/res = {n:.6g})")
    return int(round(n))


def fullsky(nrows: int):
    """(shape, wcs) of the full-sky Fejer-1 CAR grid with ``nrows`` rows (2·nrows columns)."""
    from pixell import enmap

    shape, wcs = enmap.fullsky_geometry(res=np.pi / int(nrows), variant="fejer1")
    return (int(shape[-2]), int(shape[-1])), wcs


def pixel_centres(shape, wcs) -> tuple[np.ndarray, np.ndarray]:
    """(dec of each row, RA of each column) in degrees, from the (separable CAR) WCS; RA
    continuous along the columns (not wrapped)."""
    ny, nx = shape
    y = np.arange(ny, dtype=float)
    x = np.arange(nx, dtype=float)
    cdelt, crpix, crval = wcs.wcs.cdelt, wcs.wcs.crpix, wcs.wcs.crval
    dec = crval[1] + (y + 1 - crpix[1]) * cdelt[1]
    ra = crval[0] + (x + 1 - crpix[0]) * cdelt[0]
    return dec, ra


def _index_range(centres, lo, hi, name):
    inside = np.nonzero((centres >= lo - _TOL) & (centres <= hi + _TOL))[0]
    if inside.size == 0:
        raise ValueError(f"{name} [{lo:g}, {hi:g}] holds no pixel centre at this resolution")
    return int(inside.min()), int(inside.max())


def _ra_columns(wcs, nx: int, ra_range):
    """First and last column (possibly outside 0 … nx−1) of the RA interval."""
    a0, a1 = (float(a) for a in ra_range)
    width = (a1 - a0) % 360.0
    if width == 0.0:
        if a1 == a0:
            raise ValueError(f"ra_range_deg {list(ra_range)} is empty")
        width = 360.0
    step = abs(float(wcs.wcs.cdelt[0]))
    ra0 = pixel_centres((1, 1), wcs)[1][0]  # RA of column 0; RA decreases with x
    sign = np.sign(wcs.wcs.cdelt[0])
    mid_x = ((a0 + 0.5 * width) - ra0) / (sign * step)
    shift = np.round((mid_x - 0.5 * (nx - 1)) / nx)  # the copy of the interval nearest the grid
    lo = a0 + 360.0 * shift  # x(ra + 360 k) = x(ra) − k·nx
    xs = np.sort([(lo - ra0) / (sign * step), (lo + width - ra0) / (sign * step)])
    x0, x1 = int(np.ceil(xs[0] - 1e-7)), int(np.floor(xs[1] + 1e-7))
    if x1 - x0 + 1 >= nx:
        return 0, nx - 1
    if x1 < x0:
        raise ValueError(f"ra_range_deg {list(ra_range)} holds no pixel centre at this resolution")
    return x0, x1


def footprint_geometry(nrows: int, dec_range=None, ra_range=None):
    """(shape, wcs): the pixels of the full-sky grid with ``nrows`` rows whose centres lie in
    ``dec_range`` × ``ra_range`` (degrees; None: all), a WCS slice of that grid."""
    shape, wcs = fullsky(nrows)
    ny, nx = shape
    y0, y1, x0, x1 = 0, ny - 1, 0, nx - 1
    if dec_range is not None:
        d0, d1 = sorted(float(d) for d in dec_range)
        if d0 < -90 - _TOL or d1 > 90 + _TOL:
            raise ValueError(f"dec_range_deg {list(dec_range)} must lie within [-90, 90]")
        y0, y1 = _index_range(pixel_centres(shape, wcs)[0], d0, d1, "dec_range_deg")
    if ra_range is not None:
        x0, x1 = _ra_columns(wcs, nx, ra_range)
    if (y0, y1, x0, x1) == (0, ny - 1, 0, nx - 1):
        return shape, wcs
    wcs = wcs.deepcopy()
    wcs.wcs.crpix = wcs.wcs.crpix - np.array([x0, y0], dtype=float)
    return (y1 - y0 + 1, x1 - x0 + 1), wcs


def is_fullsky(shape, wcs) -> bool:
    """Whether the rows span 180° of declination (Fejer-1: N rows of side 180°/N; or a
    Clenshaw–Curtis map from elsewhere: N + 1 rows with centres at the poles) and the
    columns 360° of RA."""
    dy, dx = (abs(float(c)) for c in wcs.wcs.cdelt[::-1])
    if abs(shape[1] * dx - 360.0) >= 1e-6 * dx:
        return False
    if abs(shape[0] * dy - 180.0) < 1e-6 * dy:
        return True
    dec = pixel_centres(shape, wcs)[0]
    return bool(abs((shape[0] - 1) * dy - 180.0) < 1e-6 * dy and abs(abs(dec[0]) - 90.0) < 1e-6 * dy)


def footprint_of(shape, wcs):
    """(dec_range, ra_range) in degrees covering a geometry's pixels (their outer edges; None
    for a full range), to rebuild the same footprint at another resolution."""
    dec, ra = pixel_centres(shape, wcs)
    dy, dx = (abs(float(c)) for c in wcs.wcs.cdelt[::-1])
    dec_range = None
    if abs(shape[0] * dy - 180.0) >= 1e-6 * dy:
        dec_range = (max(-90.0, float(dec.min()) - 0.5 * dy), min(90.0, float(dec.max()) + 0.5 * dy))
    ra_range = None
    if abs(shape[1] * dx - 360.0) >= 1e-6 * dx:
        lo = float(ra.min()) - 0.5 * dx
        ra_range = (lo % 360.0, (lo + shape[1] * dx) % 360.0)
    return dec_range, ra_range
