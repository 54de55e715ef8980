"""Per-channel split maps: a folder of FITS files, or arrays held in memory.

Layout on disk: ``DIR/maps/{channel}_split{k}.fits`` (μK_CMB, CAR), optional
``DIR/mask.fits``. FITS headers may carry ``FREQ`` (GHz) and ``FWHM`` (arcmin) of the channel.
:func:`find_split_maps` opens and checks every file before any work
(:mod:`.map_files`; ``docs/conventions.md``, "Bad input").

:class:`SplitMapSet` (from :func:`find_split_maps`) reads the files one map at a time;
:class:`ArraySplitMaps` offers the same interface (``geometry``, ``channels``,
``n_splits``, ``headers``, ``read(channel, k)``, ``mask()``) over arrays, so the source
pipeline and the ILC run unchanged on an in-memory simulated sky.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..flatsky.geometry import FlatSkyGeometry
from ..readers import InputError
from .map_files import check_map_data, check_mask, header_cards, read_map_file

__all__ = ["SplitMapSet", "ArraySplitMaps", "find_split_maps"]

_NAME = re.compile(r"^(?P<channel>.+)_split(?P<k>\d+)\.fits$")


@dataclass
class SplitMapSet:
    """The split-map files of a directory: ``files[channel][k]`` and their common geometry."""

    root: Path
    files: dict
    geometry: FlatSkyGeometry
    headers: dict
    kind: str = "header"
    lmax: float | None = None

    @property
    def channels(self) -> list:
        return list(self.files)

    @property
    def n_splits(self) -> int:
        return len(next(iter(self.files.values())))

    def read(self, channel: str, k: int) -> np.ndarray:
        """One split map (ny, nx) in μK; checked against the common geometry."""
        path = self.files[channel][k]
        g, data, _ = read_map_file(path, kind=self.kind, lmax=self.lmax)
        if not _same_geometry(g, self.geometry):
            raise InputError(f"map {path} has a different geometry from the other maps")
        return check_map_data(data, path)

    def mask(self) -> np.ndarray:
        """``DIR/mask.fits`` if present (finite, in [0, 1], not zero everywhere), else ones."""
        path = self.root / "mask.fits"
        if not path.is_file():
            return np.ones(self.geometry.shape)
        return check_mask(path, self.geometry.shape, self.kind)

    def describe(self, channel: str) -> str:
        """The files of ``channel``, for error messages."""
        return f"the maps {self.files[channel][0].parent}/{channel}_split*.fits"


class ArraySplitMaps:
    """Split maps in memory, with the interface of :class:`SplitMapSet`.

    ``maps``: ``{channel: [split 0, split 1, ...]}`` of (ny, nx) arrays in μK_CMB (every
    channel the same number of splits); ``freq_ghz`` / ``fwhm_arcmin``: per-channel band
    centre and beam (they play the FITS cards FREQ / FWHM); ``mask``: the apodized mask
    (default: none, i.e. ones). ``read`` returns a new float64 array, as a file read does.
    """

    root = None

    def __init__(self, geometry: FlatSkyGeometry, maps: dict, freq_ghz: dict | None = None,
                 fwhm_arcmin: dict | None = None, mask: np.ndarray | None = None):
        if not maps:
            raise ValueError("no split maps given")
        counts = {c: len(v) for c, v in maps.items()}
        if len(set(counts.values())) > 1 or 0 in counts.values():
            raise ValueError(f"channels must have the same (non-zero) number of splits: {counts}")
        for c, ms in maps.items():
            for k, m in enumerate(ms):
                geometry.check_map(np.asarray(m), f"map {c} split {k}")
        if mask is not None:
            mask = geometry.check_map(np.asarray(mask, float), "mask")
            if mask.min() < 0 or mask.max() > 1:
                raise ValueError("the mask must hold values in [0, 1]")
        self.geometry = geometry
        self._maps = {c: list(v) for c, v in maps.items()}
        self._mask = mask
        self.headers = {}
        for c in maps:
            h = {}
            if freq_ghz and c in freq_ghz:
                h["FREQ"] = float(freq_ghz[c])
            if fwhm_arcmin and c in fwhm_arcmin:
                h["FWHM"] = float(fwhm_arcmin[c])
            self.headers[c] = h

    @classmethod
    def from_realization(cls, realization, mask: np.ndarray | None = None) -> ArraySplitMaps:
        """The maps of a simulated sky (:class:`ksztri_infer.sky.SkyRealization`)."""
        chans = realization.channels
        return cls(realization.geometry, realization.maps,
                   {c.name: c.freq_ghz for c in chans}, {c.name: c.fwhm_arcmin for c in chans},
                   mask)

    @property
    def channels(self) -> list:
        return list(self._maps)

    @property
    def n_splits(self) -> int:
        return len(next(iter(self._maps.values())))

    def read(self, channel: str, k: int) -> np.ndarray:
        return np.array(self._maps[channel][k], dtype=np.float64)

    def mask(self) -> np.ndarray:
        return np.ones(self.geometry.shape) if self._mask is None else self._mask

    def describe(self, channel: str) -> str:
        """``channel``'s maps, for error messages."""
        return f"the {channel} maps"

    def select(self, channels) -> ArraySplitMaps:
        """The same maps restricted to (and ordered as) ``channels``."""
        missing = [c for c in channels if c not in self._maps]
        if missing:
            raise ValueError(f"channel(s) {missing} not found; have {self.channels}")
        out = ArraySplitMaps.__new__(ArraySplitMaps)
        out.geometry, out._mask = self.geometry, self._mask
        out._maps = {c: self._maps[c] for c in channels}
        out.headers = {c: self.headers[c] for c in channels}
        return out


def _same_geometry(a: FlatSkyGeometry, b: FlatSkyGeometry) -> bool:
    """Same backend, shape, pixel size and (when both have one) sky position of the corner pixels."""
    if type(a) is not type(b) or not a.same_grid(b, rtol=1e-6):
        return False
    if a.wcs is None or b.wcs is None:
        return True
    corners = [[0, 0], [a.shape[1] - 1, a.shape[0] - 1]]
    return bool(np.allclose(a.wcs.wcs_pix2world(corners, 0), b.wcs.wcs_pix2world(corners, 0), atol=1e-6))


def find_split_maps(directory, channels=None, kind: str = "header", lmax: float | None = None) -> SplitMapSet:
    """Index ``directory/maps`` (or ``directory`` itself if it holds the FITS files).

    The backend is each file's ``KSZBACK`` card (absent: flat) or ``kind`` (``flat`` /
    ``car``: a config forcing it); CAR geometries get alms to ``lmax`` (default N − 1;
    :mod:`ksztri_infer.maps_backend`). Maps of different backends are refused.

    All maps must share one geometry and every channel must have splits 0..m−1 with the
    same m. Every file is read once and checked before any work (:mod:`.map_files`: a
    readable 2D map with a WCS, finite, not constant, FREQ/FWHM cards > 0 and the same in
    every split of a channel), and so is ``mask.fits`` when present; errors name the
    offending channel or file. No map is kept in memory.
    """
    root = Path(directory)
    if not root.is_dir():
        raise ValueError(f"--maps: {root} is not a folder" if root.exists()
                         else f"--maps: folder {root} does not exist")
    mdir = root / "maps" if (root / "maps").is_dir() else root
    found: dict = {}
    for p in sorted(mdir.glob("*_split*.fits")):
        m = _NAME.match(p.name)
        if m:
            found.setdefault(m["channel"], {})[int(m["k"])] = p
    if not found:
        raise ValueError(f"--maps: no {{channel}}_split{{k}}.fits maps in {mdir}")
    if channels is not None:
        missing = [c for c in channels if c not in found]
        if missing:
            raise ValueError(f"config key channels: channel(s) {missing} not found in {mdir}; "
                             f"found {sorted(found)}")
        found = {c: found[c] for c in channels}
    geometry, headers = _check_files({ch: [splits[k] for k in sorted(splits)]
                                      for ch, splits in found.items()}, kind, lmax)
    for ch, splits in found.items():
        missing = sorted(set(range(max(splits) + 1)) - set(splits))
        if missing:
            raise ValueError(f"channel {ch} is missing split(s) {missing} in {mdir}")
    counts = {ch: len(v) for ch, v in found.items()}
    if len(set(counts.values())) > 1:
        raise ValueError(f"channels have different numbers of splits: {counts}")
    files = {ch: [splits[k] for k in range(len(splits))] for ch, splits in found.items()}
    out = SplitMapSet(mdir.parent if mdir != root else root, files, geometry, headers, kind, lmax)
    out.mask()  # read and checked now, before any work
    return out


def _res(g) -> str:
    """The pixel size in arcmin, for messages."""
    return " × ".join(f"{r:.4g}" for r in np.broadcast_to(np.asarray(g.res_arcmin, float), (2,)))


def _check_files(files: dict, kind: str = "header", lmax: float | None = None):
    """The common geometry and each channel's first header, every file read and checked."""
    headers, geometry, ref = {}, None, None
    for ch, paths in files.items():
        cards = None
        for path in paths:
            g, data, header = read_map_file(path, kind=kind, lmax=lmax)
            if geometry is None:
                geometry, ref = g, path
            elif type(g) is not type(geometry):
                raise InputError(f"map {path} is a {type(g).__name__} map (FITS card KSZBACK), but "
                                 f"{ref.name} is a {type(geometry).__name__} one "
                                 "(all maps must share one backend)")
            elif not _same_geometry(g, geometry):
                raise InputError(
                    f"map {path} has geometry {g.shape} at {_res(g)}′, but {ref.name} has "
                    f"{geometry.shape} at {_res(geometry)}′ (all maps must share one geometry)"
                )
            check_map_data(data, path)
            del data
            c = header_cards(header, path)
            if cards is None:
                headers[ch], cards = header, c
            for key in set(c) & set(cards):
                if not np.isclose(c[key], cards[key], rtol=1e-9, atol=0.0):
                    raise InputError(f"map {path}: FITS card {key} = {c[key]:g}, but {paths[0].name} "
                                     f"has {cards[key]:g} (the splits of {ch} must agree)")
    return geometry, headers
