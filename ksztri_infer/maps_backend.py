"""Which harmonic backend a map file belongs to, and its geometry (``docs/sphere.md``,
"Reading maps: the backend from the header").

Both simulators write CAR WCSs, so the WCS cannot decide: the FITS card ``KSZBACK`` does
(``sky/writer.py``). ``'flat'`` or no card: :class:`~ksztri_infer.flatsky.FlatSkyGeometry`
from the header, exactly as before the card existed; ``'car'``:
:class:`~ksztri_infer.sphere.CarGeometry` of the header's shape and WCS, with alms of
band-limit ``lmax`` — by default N − 1 for N = 180°/Δδ rows of the full-sky grid (the
largest band-limit the Fejer-1 grid transforms exactly, the backend's default), or the
band-limit a command needs (e.g. the ILC's ``lmax``), capped at N − 1. Any other value is
one :class:`~ksztri_infer.readers.InputError` naming the file and the card. A command's
config may force the backend (``geometry.kind``: ``flat`` or ``car`` instead of
``header``). The sphere backend (pixell) is imported only when a CAR map is read.
"""

from __future__ import annotations

import warnings

from .readers import InputError

__all__ = ["BACKENDS", "CARD", "backend_of", "header_map_geometry", "band_limited", "output_cards"]

#: the FITS card naming a map's backend
CARD = "KSZBACK"
#: its values (and the ``geometry.kind`` values a config may force)
BACKENDS = ("flat", "car")


def backend_of(header, path, kind: str = "header") -> str:
    """``'flat'`` or ``'car'``: ``kind`` when it is one of them (a config forcing it), else
    the header's ``KSZBACK`` card (absent: ``'flat'``)."""
    if kind in BACKENDS:
        return kind
    if kind != "header":
        raise ValueError(f"geometry kind must be 'header', 'flat' or 'car', got {kind!r}")
    value = header.get(CARD)
    if value is None:
        return "flat"
    v = str(value).strip().lower() if isinstance(value, str) else None
    if v not in BACKENDS:
        raise InputError(f"map {path}: FITS card {CARD} = {value!r} names no backend; "
                         f"expected one of {list(BACKENDS)} (or no card: flat)")
    return v


def header_map_geometry(header, path, kind: str = "header", lmax: float | None = None):
    """The geometry of a 2D map from its header: flat (``FlatSkyGeometry.from_header``, any
    failure raised as it is) or CAR (``CarGeometry(shape, wcs, lmax)``, band-limit as in the
    module doc; a header that is no CAR map is an InputError naming ``path``)."""
    if backend_of(header, path, kind) == "flat":
        from .flatsky.geometry import FlatSkyGeometry

        return FlatSkyGeometry.from_header(header)
    from astropy.wcs import WCS

    from .sphere import CarGeometry

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # astropy.wcs notes about cards it fixed
            wcs = WCS(header, naxis=2)
        shape = (int(header["NAXIS2"]), int(header["NAXIS1"]))
        g = CarGeometry(shape, wcs)
        return g if lmax is None else band_limited(g, lmax)
    except Exception as exc:  # astropy WCS errors, a missing card, a non-CAR projection
        raise InputError(f"map {path}: {CARD} = 'car' but no usable CAR geometry in its header "
                         f"({' '.join(str(exc).split())[:160]})") from exc


def band_limited(geometry, lmax: float):
    """``geometry`` with harmonic band-limit at most ⌈lmax⌉: a CAR geometry on the same
    pixels with alms to min(⌈lmax⌉, its ``lmax``); a flat geometry unchanged (its harmonic
    grid is the pixels' FFT lattice)."""
    if getattr(geometry, "kernel_form", "cartesian") != "casimir":
        return geometry
    import math

    want = min(int(math.ceil(float(lmax) - 1e-9)), int(geometry.lmax))
    if want == geometry.lmax:
        return geometry
    return type(geometry)(geometry.shape, geometry.wcs, want)


def output_cards(geometry) -> tuple[dict, object]:
    """``(header cards, wcs)`` to write a map of ``geometry`` with: a CAR geometry's maps
    carry ``KSZBACK = 'car'`` and its own WCS; flat maps ``({}, None)`` (the writer's WCS,
    no card: files as before)."""
    if getattr(geometry, "kernel_form", "cartesian") != "casimir":
        return {}, None
    return {CARD: "car"}, geometry.wcs
