"""The measurement's FITS map reader: the backend from the header (``docs/sphere.md``,
"Reading maps: the backend from the header"; ``docs/measurement.md``, "Bad input").

A map without the ``KSZBACK`` card (or ``'flat'``) is read exactly as before the card
existed (:func:`ksztri_infer.flatsky.io.header_geometry`: the same geometry, the same
errors); ``'car'`` gives a :class:`~ksztri_infer.sphere.CarGeometry` of the header's
pixels (:func:`ksztri_infer.maps_backend.header_map_geometry`, default band-limit);
any other card value is one :class:`~ksztri_infer.readers.InputError` naming the file.
``kind`` (``header``, ``flat``, ``car``) forces the backend as ``geometry.kind`` does in
the ILC's config.
"""

from __future__ import annotations

from pathlib import Path

from ..flatsky.io import header_geometry
from ..maps_backend import backend_of, header_map_geometry
from ..readers import InputError, read_fits_hdu, read_map_hdu, require_map_data

__all__ = ["read_geometry", "read_map"]


def _geometry(header, path, what: str, kind: str, lmax):
    if backend_of(header, path, kind) == "flat":
        return header_geometry(header, path, what)  # today's flat reader, unchanged
    if header.get("NAXIS") != 2:
        raise InputError(f"{what} {path}: expected a 2D map, the header has NAXIS = {header.get('NAXIS')}")
    return header_map_geometry(header, path, "car", lmax)


def read_geometry(path, what: str = "map file", kind: str = "header", lmax: float | None = None):
    """The geometry of a 2D FITS map from its header alone (the data are not read; a file
    shorter than its header says is refused). ``lmax``: a CAR geometry's band-limit (capped
    at N − 1; None: N − 1); ignored for flat maps."""
    _, header = read_fits_hdu(path, 0, what, header_only=True)
    return _geometry(header, path, what, kind, lmax)


def read_map(path, what: str = "map file", kind: str = "header", lmax: float | None = None):
    """``(geometry, data)`` of a 2D FITS map, data float64 (ny, nx) in the file's units;
    the checks of :func:`ksztri_infer.flatsky.io.read_map` (2D, real, the header's shape,
    no NaN or inf), each an InputError naming ``path``; ``lmax`` as in :func:`read_geometry`."""
    path = Path(path)
    data, header = read_map_hdu(path, 0, what)
    geometry = _geometry(header, path, what, kind, lmax)
    require_map_data(data, geometry.shape, path, what)
    return geometry, data
