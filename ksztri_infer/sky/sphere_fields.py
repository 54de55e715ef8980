"""The sky components that the simulator builds in pixels, on the sphere (``docs/sphere.md``).

The curved-sky counterparts of the flat grid's painting and noise code, for a CAR geometry
of the backend (:class:`ksztri_infer.sphere.CarGeometry`: alms in healpy ordering,
a_ℓm = ∫ Y*_ℓm T dΩ). The models (counts, Y and θ500 distributions, profiles, SEDs, noise
spectra) are those of :mod:`.sources`, :mod:`.tsz`, :mod:`.noise` and ``instruments``;
only the geometry differs:

* positions are uniform on the sphere within the footprint (sin dec uniform), the mean
  number is n̄ × ``footprint_area_sr``;
* points are transformed as deltas at the centre of the pixel holding them (Σ_i w_i
  Y*_ℓm(n̂_p(i)) exactly, no pixel window, position snapped by ≤ half a pixel as on the
  flat grid: :func:`ksztri_infer.sphere.simtools.pixel_delta_alm`, one SHT over the
  footprint); a cluster's GNFW profile is the isotropic harmonic filter u(ℓ θ500) (the
  flat-sky transform of the projected profile; its difference from the spherical
  Legendre transform is O(θ²) ≲ 1e-6 for θ500 of arcminutes), with the same ln θ500
  binning and first-order Taylor term as on the grid;
* noise: white in pixels (variance w²/a_i for pixel area a_i, so C_ℓ = w² to the pixel
  scale) plus the 1/f excess N_ℓ − w² drawn in harmonic space, divided by √h of a hit map
  normalised to ⟨1/h⟩ = 1 (area-weighted) over the footprint.

The sphere backend is imported lazily (pixell costs 1.7 s at import).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..flatsky import ARCMIN
from ..instruments import noise_spectrum
from ..profiles import gnfw_fourier_profile
from ..seds import uk_per_jy_sr
from .sources import MAX_SOURCES, SourceCatalog
from .tsz import ClusterCatalog

__all__ = ["SphereSourceCatalog", "SphereClusterCatalog", "draw_sources", "draw_clusters",
           "paint_points", "paint_y", "hit_map", "white_level", "noise_map", "lensed_cmb", "radec_of"]


@dataclass
class SphereSourceCatalog(SourceCatalog):
    """A :class:`SourceCatalog` on the sphere: ``y_arcmin``/``x_arcmin`` are CAR pixel
    coordinates × res from the map's first-pixel corner, ``pix`` the nearest pixel, and
    ``dec_deg``/``ra_deg`` the drawn positions (painted at the centre of pixel ``pix``)."""

    dec_deg: np.ndarray = None
    ra_deg: np.ndarray = None


@dataclass
class SphereClusterCatalog(ClusterCatalog):
    """A :class:`ClusterCatalog` on the sphere (positions as :class:`SphereSourceCatalog`)."""

    dec_deg: np.ndarray = None
    ra_deg: np.ndarray = None


def _positions(geometry, n: int, rng):
    """(y_arcmin, x_arcmin, pix, dec_deg, ra_deg) of ``n`` uniform positions on the footprint."""
    from ..sphere.simtools import pixel_index, uniform_points

    ypix, xpix, dec, ra = uniform_points(geometry.shape, geometry.wcs, n, rng)
    res = _res(geometry)
    return ((ypix + 0.5) * res, (xpix + 0.5) * res, pixel_index(geometry.shape, ypix, xpix),
            np.rad2deg(dec), np.rad2deg(ra))


def _res(geometry) -> float:
    return float(abs(geometry.wcs.wcs.cdelt[1]) * 60.0)


def radec_of(geometry, y_arcmin, x_arcmin):
    """(dec, ra) in radians of positions given as pixel coordinates × res from the map's
    first-pixel corner (the ``y_arcmin``/``x_arcmin`` of injected sources and holes)."""
    from ..sphere.simtools import pix_to_radec

    res = _res(geometry)
    return pix_to_radec(geometry.shape, geometry.wcs, np.asarray(y_arcmin, float) / res - 0.5,
                        np.asarray(x_arcmin, float) / res - 0.5)


def _poisson(lam: float, what: str, rng) -> int:
    if lam > MAX_SOURCES:
        raise ValueError(f"{what}: {lam:.3g} expected on the footprint, more than {MAX_SOURCES}")
    return int(rng.poisson(lam))


def draw_sources(population, geometry, rng) -> SphereSourceCatalog:
    """Poisson sources of ``population`` (radio or dusty) on the footprint: the number, the
    positions, then the fluxes and SED parameters (``draw_fluxes``), all from ``rng``."""
    n = _poisson(population.mean_number(geometry.footprint_area_sr), type(population).__name__, rng)
    y, x, pix, dec, ra = _positions(geometry, n, rng)
    s, params = population.draw_fluxes(n, rng)
    return SphereSourceCatalog(y, x, pix, s, params, dec_deg=dec, ra_deg=ra)


def draw_clusters(population, geometry, rng) -> SphereClusterCatalog:
    """Poisson tSZ clusters on the footprint (number, positions, then Y and θ500)."""
    n = _poisson(population.n_per_sr * geometry.footprint_area_sr, "clusters", rng)
    y, x, pix, dec, ra = _positions(geometry, n, rng)
    y_int, theta = population.draw_properties(n, rng)
    return SphereClusterCatalog(y, x, pix, y_int, theta, dec_deg=dec, ra_deg=ra)


def paint_points(geometry, pix, flux_jy, nu_ghz: float) -> np.ndarray:
    """Alms (μK_CMB·sr) of point sources of flux ``flux_jy`` (Jy) at ``nu_ghz`` in pixels
    ``pix``, unbeamed: uk_per_jy_sr(ν) Σ_i S_i Y*_ℓm(n̂_p(i))."""
    from ..sphere.simtools import pixel_delta_alm

    w = np.asarray(flux_jy, float) * uk_per_jy_sr(nu_ghz)
    return pixel_delta_alm(geometry.shape, geometry.wcs, pix, w, geometry.lmax)


def paint_y(geometry, cat: SphereClusterCatalog, bin_width: float = 0.2) -> np.ndarray:
    """Alms of the Compton-y field (y·sr) of a cluster catalogue, unbeamed: per ln θ500 bin
    of centre c, Σ_i Y_i δ_i filtered by u(ℓ e^c) plus Σ_i Y_i (ln θ_i − c) δ_i by its
    log-derivative (``docs/simulator.md``, "tSZ clusters"; δ_i at the pixel centre)."""
    from ..sphere.simtools import pixel_delta_alm

    if bin_width <= 0 or bin_width > 1:
        raise ValueError(f"bin_width must be in (0, 1], got {bin_width}")
    out = np.zeros(geometry.hshape, dtype=complex)
    if len(cat) == 0:
        return out
    ell = np.arange(geometry.lmax + 1, dtype=float)
    lnth = np.log(cat.theta500 * ARCMIN)
    ib = np.floor(lnth / bin_width).astype(np.int64)
    weight = cat.y_int * ARCMIN**2
    for b in np.unique(ib):
        sel = ib == b
        c = (b + 0.5) * bin_width
        q = ell * np.exp(c)
        for w, deriv in ((weight[sel], False), (weight[sel] * (lnth[sel] - c), True)):
            a = pixel_delta_alm(geometry.shape, geometry.wcs, cat.pix[sel], w, geometry.lmax)
            out += geometry.filter_harm(a, gnfw_fourier_profile(q, derivative=deriv))
    return out


def _areas(geometry) -> np.ndarray:
    return np.broadcast_to(np.asarray(geometry.pixel_areas(), float), geometry.shape)


def hit_map(geometry, rng, scatter: float = 0.3, ell_scale: float = 100.0) -> np.ndarray:
    """Relative hit counts h > 0 on the CAR pixels: h ∝ exp(s g − s²/2), g a Gaussian field
    of power ∝ exp(−(ℓ/ℓ_s)²) scaled to unit area-weighted variance, normalised so that
    the area-weighted mean of 1/h over the footprint is 1 (as :func:`.noise.hit_map`)."""
    if scatter < 0 or ell_scale <= 0:
        raise ValueError(f"need scatter ≥ 0 and ell_scale > 0, got {scatter}, {ell_scale}")
    if scatter == 0:
        return np.ones(geometry.shape)
    ell = np.arange(geometry.lmax + 1, dtype=float)
    shape = np.exp(-((ell / ell_scale) ** 2))
    shape[0] = 0.0
    g = geometry.harm2map(geometry.gaussian_harm(shape, rng, "hit-map shape"))
    a = _areas(geometry)
    mean = np.sum(a * g) / np.sum(a)
    sd = np.sqrt(np.sum(a * (g - mean) ** 2) / np.sum(a))
    g = g / sd if sd > 0 else g
    h = np.exp(scatter * g - 0.5 * scatter**2)
    return h * (np.sum(a / h) / np.sum(a))


def white_level(white_uk_arcmin: float) -> float:
    """w² (μK² sr) of a white level in μK·arcmin (``instruments.noise_spectrum`` without 1/f)."""
    return float(noise_spectrum(1, white_uk_arcmin)[1])


def noise_map(geometry, nl: np.ndarray, white: float, rng, hits=None) -> np.ndarray:
    """One noise map (μK) of power ``nl`` (ℓ-indexed μK² sr; white level ``white`` = w²):
    white pixel noise of variance w²/a_i, then the harmonic 1/f excess max(N_ℓ − w², 0)
    (ℓ ≥ 1, drawn by the backend), divided by √``hits``. Draw order: pixels, then alms."""
    m = rng.standard_normal(geometry.shape) * np.sqrt(white / _areas(geometry))
    red = np.clip(np.asarray(nl, float) - white, 0.0, None)
    red[0] = 0.0
    if np.any(red > 0):
        m += geometry.harm2map(geometry.gaussian_harm(red, rng, "1/f noise"))
    if hits is not None:
        m /= np.sqrt(hits)
    return m


def lensed_cmb(geometry, rng_unlensed, rng_phi, spectra, lensed: bool = True) -> np.ndarray:
    """Alms (μK·sr) of a (lensed) CMB temperature: T̃ and φ drawn by the backend to its
    ``lmax``, T̃ remapped on the sphere by ∇φ (:func:`ksztri_infer.sphere.simtools.lens_map`)
    and transformed back. ``lensed=False``: T̃'s alms."""
    t = geometry.gaussian_harm(spectra.tt_unlensed, rng_unlensed, "tt_unlensed")
    if not lensed:
        return t
    from ..sphere.simtools import lens_map

    phi = geometry.gaussian_harm(spectra.pp, rng_phi, "pp")
    return geometry.map2harm(lens_map(geometry.shape, geometry.wcs, t, phi))
