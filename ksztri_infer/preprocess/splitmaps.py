"""Per-channel split maps: a folder of FITS files, or arrays held in memory.

Layout on disk: ``DIR/maps/{channel}_split{k}.fits`` (μK_CMB, CAR), optional
``DIR/mask.fits``. FITS headers may carry ``FREQ`` (GHz) and ``FWHM`` (arcmin) of the channel.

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
from ..flatsky.io import read_map

__all__ = ["SplitMapSet", "ArraySplitMaps", "find_split_maps"]

_NAME = re.compile(r"^(?P<channel>.+)_split(?P<k>\d+)\.fits$")


@dataclass
class SplitMapSet:
    """The split-map files of a directory: ``files[channel][k]`` and their common geometry."""

    root: Path
    files: dict
    geometry: FlatSkyGeometry
    headers: dict

    @property
    def channels(self) -> list:
        return list(self.files)

    @property
    def n_splits(self) -> int:
        return len(next(iter(self.files.values())))

    def read(self, channel: str, k: int) -> np.ndarray:
        """One split map (ny, nx) in μK; checked against the common geometry."""
        g, data = read_map(self.files[channel][k])
        if not _same_geometry(g, self.geometry):
            raise ValueError(f"{self.files[channel][k]} has a different geometry from the other maps")
        return data

    def mask(self) -> np.ndarray:
        """``DIR/mask.fits`` if present, else ones."""
        path = self.root / "mask.fits"
        if not path.is_file():
            return np.ones(self.geometry.shape)
        g, m = read_map(path)
        if g.shape != self.geometry.shape:
            raise ValueError(f"{path} has shape {g.shape}, the maps have {self.geometry.shape}")
        if m.min() < 0 or m.max() > 1:
            raise ValueError(f"{path} must hold values in [0, 1]")
        return m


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
    """Same shape, pixel size and (when both have one) sky position of the corner pixels."""
    if not a.same_grid(b, rtol=1e-6):
        return False
    if a.wcs is None or b.wcs is None:
        return True
    corners = [[0, 0], [a.shape[1] - 1, a.shape[0] - 1]]
    return bool(np.allclose(a.wcs.wcs_pix2world(corners, 0), b.wcs.wcs_pix2world(corners, 0), atol=1e-6))


def find_split_maps(directory, channels=None) -> SplitMapSet:
    """Index ``directory/maps`` (or ``directory`` itself if it holds the FITS files).

    All maps must share one geometry (checked from the headers) and every channel must
    have splits 0..m−1 with the same m; errors name the offending channel or file.
    Nothing is read but the headers.
    """
    from astropy.io import fits

    root = Path(directory)
    if not root.is_dir():
        raise ValueError(f"--maps: folder {root} does not exist")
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
            raise ValueError(f"channel(s) {missing} not found in {mdir}; found {sorted(found)}")
        found = {c: found[c] for c in channels}
    headers, geometry, ref = {}, None, None
    for ch, splits in found.items():
        for k, path in sorted(splits.items()):
            with fits.open(path) as hdul:
                header = hdul[0].header.copy()
            if k == min(splits):
                headers[ch] = header
            g = FlatSkyGeometry.from_header(header)
            if geometry is None:
                geometry, ref = g, path
            elif not _same_geometry(g, geometry):
                raise ValueError(
                    f"{path.name} has geometry {g.shape} at {g.res_arcmin}', but {ref.name} has "
                    f"{geometry.shape} at {geometry.res_arcmin}' (all maps must share one geometry)"
                )
    for ch, splits in found.items():
        missing = sorted(set(range(max(splits) + 1)) - set(splits))
        if missing:
            raise ValueError(f"channel {ch} is missing split(s) {missing} in {mdir}")
    counts = {ch: len(v) for ch, v in found.items()}
    if len(set(counts.values())) > 1:
        raise ValueError(f"channels have different numbers of splits: {counts}")
    files = {ch: [splits[k] for k in range(len(splits))] for ch, splits in found.items()}
    return SplitMapSet(mdir.parent if mdir != root else root, files, geometry, headers)
