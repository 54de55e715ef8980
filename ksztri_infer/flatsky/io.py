"""FITS map I/O with astropy (flat TAN/CAR patches, μK_CMB). The atomic writers
:class:`atomic_path` and :class:`atomic_dir` live in :mod:`ksztri_infer.outputs`
(``docs/conventions.md``, "Atomic outputs") and are re-exported here."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..outputs import atomic_dir, atomic_path
from .geometry import FlatSkyGeometry

__all__ = ["read_map", "write_map", "atomic_path", "atomic_dir"]


def read_map(path, hdu: int = 0) -> tuple[FlatSkyGeometry, np.ndarray]:
    """Read a 2D FITS map: returns ``(geometry, data)`` with data as float64 (ny, nx)."""
    from astropy.io import fits

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"map file {path} does not exist")
    with fits.open(path) as hdul:
        header = hdul[hdu].header
        data = np.array(hdul[hdu].data, dtype=np.float64)
    if data.ndim != 2:
        raise ValueError(f"{path}: expected a 2D map, got data of shape {data.shape}")
    geometry = FlatSkyGeometry.from_header(header)
    geometry.check_map(data, f"map {path}")
    return geometry, data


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
