"""FITS map I/O with astropy, and atomic outputs: no partial file or folder is ever left behind.

:class:`atomic_path` writes one file (a temporary sibling renamed on success);
:class:`atomic_dir` builds a whole output folder in a temporary sibling folder and moves
it into place only when everything in it succeeded. See ``docs/conventions.md``
("Atomic outputs").
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .geometry import FlatSkyGeometry

__all__ = ["read_map", "write_map", "atomic_path", "atomic_dir"]


class atomic_path:
    """Context manager yielding a temporary path that replaces ``path`` on success only."""

    def __init__(self, path):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            # mkstemp makes 0600 files: give the result the permissions of a normal file
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self.tmp, 0o666 & ~umask)
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


class atomic_dir:
    """Context manager yielding a temporary folder that becomes the folder ``path`` on success.

    The temporary folder is a hidden sibling of ``path`` (same file system, so moving it
    is a rename). On success, when ``path`` does not exist the temporary folder is renamed
    to it; when it exists (a folder) every file is moved into it (each move atomic; other
    files already in ``path`` are kept). On any failure — an exception or an interruption —
    the temporary folder is deleted, and so are parent folders it had to create: nothing
    is left behind. ``path`` existing as a file is a ``ValueError`` at entry.
    """

    def __init__(self, path):
        self.path = Path(path)

    def __enter__(self) -> Path:
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"output {self.path} exists and is not a folder")
        self._created = []  # parent folders made here, deepest last
        parent = self.path.parent
        missing = []
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        try:
            for p in reversed(missing):
                p.mkdir(exist_ok=True)
                self._created.append(p)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".part",
                                             dir=self.path.parent))
        except OSError as exc:  # name the output the user asked for, not the temporary
            self._remove_created()
            raise type(exc)(exc.errno, exc.strerror, str(self.path)) from exc
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o777 & ~umask)  # mkdtemp makes 0700 folders
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self._move_into_place()
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
            if exc_type is not None:
                self._remove_created()
        return False

    def _remove_created(self):
        for p in reversed(self._created):
            try:
                p.rmdir()
            except OSError:
                break

    def _move_into_place(self):
        if not self.path.exists():
            os.replace(self.tmp, self.path)
            return
        for p in sorted(self.tmp.rglob("*")):
            if p.is_file():
                dst = self.path / p.relative_to(self.tmp)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(p, dst)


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
