"""FITS map I/O with astropy (flat TAN/CAR patches, μK_CMB). The atomic writers
:class:`atomic_path` and :class:`atomic_dir` live in :mod:`ksztri_infer.outputs`
(``docs/conventions.md``, "Atomic outputs") and are re-exported here.

Reading a user's map never ends in a traceback: a missing, truncated or damaged file, a
header that describes no 2D CAR/TAN map, data that are not 2D real numbers or hold NaN
or inf — each is one :class:`~ksztri_infer.readers.InputError` naming the file
(``docs/conventions.md``, "Bad input"); astropy's warnings about a damaged file are
errors here, never printed.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..outputs import atomic_dir, atomic_path
from ..readers import InputError, read_fits_hdu, read_map_hdu, require_map_data
from .geometry import FlatSkyGeometry

__all__ = ["read_map", "read_geometry", "write_map", "atomic_path", "atomic_dir"]


def read_map(path, hdu: int = 0, what: str = "map file") -> tuple[FlatSkyGeometry, np.ndarray]:
    """Read a 2D FITS map: returns ``(geometry, data)`` with data as float64 (ny, nx).

    ``what`` names the file in error messages ("mask", "noise simulation" …).
    """
    path = Path(path)
    data, header = read_map_hdu(path, hdu, what)
    geometry = header_geometry(header, path, what)
    require_map_data(data, geometry.shape, path, what)
    return geometry, data


def read_geometry(path, hdu: int = 0, what: str = "map file") -> FlatSkyGeometry:
    """The geometry of a 2D FITS map from its header alone (the data are not read, but a
    file shorter than its header says is refused): checks many files before any work."""
    _, header = read_fits_hdu(path, hdu, what, header_only=True)
    return header_geometry(header, path, what)


def header_geometry(header, path, what: str = "map file") -> FlatSkyGeometry:
    """:meth:`FlatSkyGeometry.from_header` of a 2D map's header, every failure (not 2D, a
    broken or unsupported WCS, bad pixel sizes) an InputError naming ``path``."""
    from astropy.wcs import FITSFixedWarning

    if header.get("NAXIS") != 2:
        raise InputError(f"{what} {path}: expected a 2D map, the header has NAXIS = {header.get('NAXIS')}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            warnings.simplefilter("ignore", FITSFixedWarning)  # astropy's notes on cards it fixed
            return FlatSkyGeometry.from_header(header)
    except Exception as exc:  # astropy.wcs errors, KeyError of a missing card, bad pixel sizes
        raise InputError(f"{what} {path}: no usable flat-sky geometry in its header "
                         f"({_reason(exc)})") from exc


def write_map(path, data: np.ndarray, geometry: FlatSkyGeometry, header_cards: dict | None = None,
              unit: str = "uK_CMB", dtype=np.float64, wcs=None) -> None:
    """Write a 2D map atomically, with ``wcs`` or the geometry's WCS (CAR by default).

    ``dtype`` float32 halves the file size (maps in μK keep ~7 significant digits).
    """
    from astropy.io import fits

    data = geometry.check_map(data, "map")
    header = (geometry.make_wcs() if wcs is None else wcs).to_header()
    header["BUNIT"] = unit
    for k, v in (header_cards or {}).items():
        header[k] = v
    hdu = fits.PrimaryHDU(np.asarray(data, dtype=dtype), header=header)
    with atomic_path(path) as tmp:
        hdu.writeto(tmp, overwrite=True)


def _reason(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return " ".join(text.split())[:200]
