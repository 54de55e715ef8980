"""Reading a user's files: every failure is one :class:`InputError` naming the file.

A truncated or bit-flipped NPZ, a FITS file astropy cannot parse (its warnings are caught,
not printed), a missing key, an array that is not finite, a covariance that is not
positive definite: each raises ``InputError("<file>: <what is wrong>")`` — a ValueError,
so the command line prints it as one line and exits with code 2 (``docs/conventions.md``,
"Bad input"). NumPy files are read with ``allow_pickle=False``: nothing here ever
unpickles.
"""

from __future__ import annotations

import warnings
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["InputError", "load_npz", "load_array", "read_fits_hdu", "read_fits_table", "require_finite",
           "require_shape", "threads_from_env", "read_map_hdu", "require_map_data",
           "require_positive_definite"]


class InputError(ValueError):
    """Bad user input; the message names the file or key and what is wrong."""


def _exists(path: Path, what: str) -> None:
    if not path.is_file():
        raise InputError(f"{what} {path} does not exist" if what else f"{path} does not exist")


def load_npz(path, what: str = "file", keys=()) -> dict:
    """Every array of an NPZ file (``keys``: those that must be there)."""
    path = Path(path)
    _exists(path, what)
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
        raise InputError(f"{what} {path} is not a readable NPZ file ({_reason(exc)})") from exc
    missing = [k for k in keys if k not in out]
    if missing:
        raise InputError(f"{what} {path} lacks {', '.join(map(repr, missing))} "
                         f"(has {', '.join(sorted(out)) or 'nothing'})")
    return out


def load_array(path, what: str = "file") -> np.ndarray:
    """One float array from a .npy file or a whitespace-separated text table."""
    path = Path(path)
    _exists(path, what)
    try:
        if path.suffix == ".npy":
            return np.asarray(np.load(path, allow_pickle=False), dtype=float)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            return np.loadtxt(path, dtype=float)
    except (OSError, ValueError, EOFError, UserWarning) as exc:
        raise InputError(f"{what} {path} is not a readable array ({_reason(exc)})") from exc


def read_fits_hdu(path, hdu: int = 0, what: str = "FITS file", header_only: bool = False):
    """(data, header) of one HDU; astropy's warnings about a damaged file are errors here.
    ``header_only``: the data are not read (data is None), for checking many files first."""
    from astropy.io import fits

    path = Path(path)
    _exists(path, what)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with fits.open(path, memmap=False) as hdul:
                if hdu >= len(hdul):
                    raise InputError(f"{what} {path} has {len(hdul)} HDU(s), HDU {hdu} is missing")
                header = hdul[hdu].header.copy()
                data = None if header_only or hdul[hdu].data is None else np.array(hdul[hdu].data)
    except InputError:
        raise
    except Exception as exc:  # astropy raises OSError, ValueError, TypeError, its own warnings
        raise InputError(f"{what} {path} is not a readable FITS file ({_reason(exc)})") from exc
    return data, header


def read_fits_table(path, what: str = "FITS table"):
    """An astropy Table from a FITS file; its warnings about a damaged file are errors here."""
    from astropy.table import Table

    path = Path(path)
    _exists(path, what)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            return Table.read(path)
    except Exception as exc:  # astropy raises OSError, ValueError, TypeError, its own warnings
        raise InputError(f"{what} {path} is not a readable FITS table ({_reason(exc)})") from exc


def require_finite(a, what: str) -> np.ndarray:
    """``a`` as an array, or InputError if any element is NaN or infinite."""
    a = np.asarray(a)
    if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
        n = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        raise InputError(f"{what} has {n} non-finite value(s)")
    return a


def read_map_hdu(path, hdu: int = 0, what: str = "map file"):
    """``(data, header)`` of a 2D real FITS map, data float64 (InputError naming ``path``
    if the HDU holds no 2D array of real numbers)."""
    path = Path(path)
    data, header = read_fits_hdu(path, hdu, what)
    if data is None or data.ndim != 2:
        shape = None if data is None else data.shape
        raise InputError(f"{what} {path}: expected a 2D map, got data of shape {shape}")
    if data.dtype.kind not in "iuf":
        raise InputError(f"{what} {path}: expected real numbers, got data of type {data.dtype}")
    return np.asarray(data, dtype=np.float64), header


def require_map_data(data, shape, path, what: str = "map file") -> np.ndarray:
    """``data`` if it has the header's ``shape`` and no NaN or inf, else InputError naming ``path``."""
    if tuple(data.shape) != tuple(shape):
        raise InputError(f"{what} {path}: data of shape {data.shape}, the header says {tuple(shape)}")
    if not np.isfinite(np.sum(data)):  # one pass; NaN/inf anywhere makes the sum non-finite
        n = int(data.size - np.count_nonzero(np.isfinite(data)))
        raise InputError(f"{what} {path} contains NaN or inf ({n} pixel(s))")
    return data


def require_shape(a, shape, what: str, hint: str = "") -> np.ndarray:
    """``a`` as an array of ``shape`` with every element finite, else one InputError naming
    ``what`` (the backends' map and harmonic-array checks; ``hint`` follows the shape)."""
    a = np.asarray(a)
    if a.shape != tuple(shape):
        raise InputError(f"{what} has shape {a.shape}, expected {tuple(shape)}{hint}")
    if not np.isfinite(np.sum(a)):  # one pass; NaN/inf anywhere makes the sum non-finite
        raise InputError(f"{what} contains NaN or inf")
    return a


def threads_from_env(var: str) -> int:
    """A thread count from environment variable ``var`` (an integer ≥ 1), else the usable
    cores; a bad value is one InputError naming the variable."""
    import os

    env = os.environ.get(var, "").strip()
    if env:
        try:
            value = int(env)
        except ValueError as exc:
            raise InputError(f"{var} must be an integer, got {env!r}") from exc
        if value < 1:
            raise InputError(f"{var} must be >= 1, got {value}")
        return value
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


def require_positive_definite(cov, what: str) -> np.ndarray:
    """A finite, symmetric, positive-definite matrix, or InputError."""
    c = require_finite(np.asarray(cov, dtype=float), what)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise InputError(f"{what} must be a square matrix, got shape {c.shape}")
    if not np.allclose(c, c.T, rtol=1e-8, atol=0.0):
        raise InputError(f"{what} is not symmetric")
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        lo = float(np.linalg.eigvalsh(0.5 * (c + c.T)).min())
        raise InputError(f"{what} is not positive definite (smallest eigenvalue {lo:.3g})") from None
    return c


def _reason(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if "allow_pickle" in text or "pickled" in text:  # NumPy's hint to load it unsafely: never
        return "not an array file, or object arrays that would need unpickling, which is never done"
    return " ".join(text.split())[:200]
