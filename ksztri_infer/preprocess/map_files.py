"""Reading and checking the files of a split-map folder and of a run's output folder
(``docs/preprocess.md``, "Split maps").

Every failure is one :class:`~ksztri_infer.readers.InputError` naming the file
(``docs/conventions.md``, "Bad input"): a file astropy cannot parse (truncated,
bit-flipped, not FITS; its warnings are caught), a header without a CAR/TAN WCS, data that
is not a 2D map of the header's shape, NaN or infinite pixels, a constant map (no power at
ℓ > 0: an empty or zeroed file), FREQ (GHz) / FWHM (arcmin) cards that are not numbers > 0,
a mask that is not finite, outside [0, 1] or zero everywhere; a JSON file that does not
parse or lacks a key; a FITS table astropy cannot read or without a column. The data are
those of :func:`ksztri_infer.flatsky.io.read_map` (float64, the same values) and of
``astropy.table.Table.read``.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from ..maps_backend import header_map_geometry
from ..readers import InputError, read_fits_hdu, read_fits_table

__all__ = ["read_map_file", "check_map_data", "header_cards", "check_mask", "read_json", "read_table",
           "require_power", "CARDS", "EMPTY_POWER"]

#: maps whose power in the range a method uses is at most this fraction of their whole
#: power (round-off of an FFT is ~1e-32) are empty there (``ksztri sources``, ``ksztri ilc``)
EMPTY_POWER = 1e-24

#: FITS cards of a channel: card → (what it is, unit)
CARDS = {"FREQ": ("band centre", "GHz"), "FWHM": ("beam FWHM", "arcmin")}


def read_map_file(path, what: str = "map", kind: str = "header", lmax: float | None = None):
    """``(geometry, data, header)`` of a 2D FITS map (μK_CMB, float64): a readable file with
    a CAR/TAN WCS and data of its header's shape (the pixels: :func:`check_map_data`).

    The backend comes from the FITS card ``KSZBACK`` or ``kind`` (``flat``/``car`` forcing
    it), a CAR geometry with alms to ``lmax`` (:mod:`ksztri_infer.maps_backend`)."""
    data, header = read_fits_hdu(path, 0, what)
    if data is None or data.ndim != 2:
        shape = None if data is None else data.shape
        raise InputError(f"{what} {path}: expected a 2D map, got data of shape {shape}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # astropy.wcs notes about the cards it fixed
            geometry = header_map_geometry(header, path, kind, lmax)
    except InputError:
        raise
    except Exception as exc:  # astropy raises ValueError, KeyError, its own WCS errors
        raise InputError(f"{what} {path}: no usable CAR/TAN WCS in its header "
                         f"({' '.join(str(exc).split())[:160]})") from exc
    if data.shape != geometry.shape:
        raise InputError(f"{what} {path}: data of shape {data.shape}, its header says {geometry.shape}")
    return geometry, np.asarray(data, dtype=np.float64), header


def check_map_data(data, path, what: str = "map", constant_ok: bool = False) -> np.ndarray:
    """``data`` if every pixel is finite and (unless ``constant_ok``, e.g. a mask of ones)
    the map is not constant."""
    if not np.isfinite(np.sum(data)):  # one pass; NaN/inf anywhere makes the sum non-finite
        n = int(data.size - np.count_nonzero(np.isfinite(data)))
        raise InputError(f"{what} {path} has {n} NaN or infinite pixel(s)")
    if not constant_ok and data.min() == data.max():
        raise InputError(f"{what} {path} is constant (every pixel {data.flat[0]:g}): no power at ℓ > 0, "
                         "an empty or damaged map")
    return data


def header_cards(header, path) -> dict:
    """The FREQ / FWHM cards of a map header as floats (those present), each a number > 0."""
    out = {}
    for card, (name, unit) in CARDS.items():
        if card not in header:
            continue
        v = header[card]
        number = isinstance(v, (int, float, np.number)) and not isinstance(v, bool)
        if not (number and np.isfinite(v) and v > 0):
            raise InputError(f"map {path}: FITS card {card} ({name}) must be a number > 0 {unit}, "
                             f"got {v!r}")
        out[card] = float(v)
    return out


def check_mask(path, shape, kind: str = "header") -> np.ndarray:
    """The apodized mask in ``path``: a finite map of ``shape`` in [0, 1], not zero everywhere
    (``kind``: the backend, as :func:`read_map_file`)."""
    _, m, _ = read_map_file(path, "mask", kind)
    check_map_data(m, path, "mask", constant_ok=True)
    if m.shape != tuple(shape):
        raise InputError(f"mask {path} has shape {m.shape}, the maps have {tuple(shape)}")
    if m.min() < 0 or m.max() > 1:
        raise InputError(f"mask {path} must hold values in [0, 1], found {m.min():g} … {m.max():g}")
    if not np.any(m):
        raise InputError(f"mask {path} is zero everywhere")
    return m


def read_json(path, what: str, keys=()) -> dict:
    """A JSON object from ``path`` with (at least) ``keys``; ``what`` names the file's role."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path} does not exist")
    try:
        out = json.loads(path.read_text())
    except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError are ValueErrors
        raise InputError(f"{what} {path} is not readable JSON ({' '.join(str(exc).split())[:160]})") from exc
    if not isinstance(out, dict):
        raise InputError(f"{what} {path} must hold a JSON object, got {type(out).__name__}")
    missing = [k for k in keys if k not in out]
    if missing:
        raise InputError(f"{what} {path} lacks {', '.join(map(repr, missing))}")
    return out


def read_table(path, what: str, columns=()):
    """An astropy Table from a FITS file with (at least) ``columns``, each finite where
    numeric; astropy's warnings about a damaged file are errors here."""
    t = read_fits_table(path, what)
    missing = [c for c in columns if c not in t.colnames]
    if missing:
        raise InputError(f"{what} {path} lacks the column(s) {', '.join(missing)}")
    for c in columns:
        col = np.asarray(t[c])
        if col.dtype.kind in "fc" and not np.all(np.isfinite(col)):
            raise InputError(f"{what} {path}: column {c} has NaN or infinite values")
    return t


def require_power(split_set, channel: str, harm, kept, where: str) -> None:
    """The harmonic map ``harm`` of ``channel`` (a split coadd) has finite power on the
    modes ``kept`` (the range a method uses, described by ``where``), more than
    ``EMPTY_POWER`` of its whole; else InputError naming the channel's files."""
    p2 = np.abs(harm) ** 2
    p_in, p_all = float(np.sum(p2[kept])), float(np.sum(p2))
    if not (np.isfinite(p_all) and p_in > EMPTY_POWER * p_all):
        what = split_set.describe(channel) if hasattr(split_set, "describe") else f"the {channel} maps"
        raise InputError(f"{what} have no power {where} "
                         f"({'not finite' if not np.isfinite(p_all) else 'none'}): empty maps")
