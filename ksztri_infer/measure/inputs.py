"""The measurement's inputs on the analysis grid: per-split leg maps, mask, filter power.

``ksztri ilc`` writes ``ILC/<variant>/ilc_split<k>.fits`` (beam-deconvolved ILC maps of
the *masked* splits, μK_CMB) and ``ILC/ilc_spectra.npz`` (``cl_tot_<variant>``, the power
of the coadded ILC map, used as the K filter's C^tot). The maps are read once, checked
(same geometry, no NaN, every split and variant present) and cropped harmonically to the
**analysis grid**: the same patch on the smallest FFT-friendly grid whose Nyquist
multipole is at least ``lmax + Lmax/2 + band`` (``band`` leaves room for the mask's
mode coupling, see ``docs/measurement.md``, "Analysis grid"). Everything after this —
simulations, masking, filtering, K products — happens on that grid, through the
harmonic-backend protocol (``docs/harmonic_backend.md``; the FITS reader gives the
backend: :class:`~ksztri_infer.flatsky.geometry.FlatSkyGeometry` for flat maps).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..flatsky.io import read_map
from ..harmonic import HarmonicBackend

__all__ = ["LegData", "read_leg_data", "analysis_grid", "file_checksum"]


def file_checksum(path) -> str:
    """sha256 of a file's bytes (short), for cache keys."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def analysis_grid(geometry: HarmonicBackend, lmax: float, Lmax: float, band: float) -> HarmonicBackend:
    """The patch on the smallest grid with Nyquist ≥ lmax + Lmax/2 + band (never larger
    than the input grid: the input's Nyquist must reach lmax + Lmax/2)."""
    need = lmax + 0.5 * Lmax
    if geometry.nyquist < need:
        raise ValueError(
            f"the maps' Nyquist multipole {geometry.nyquist:.0f} is below lmax + Lmax/2 = {need:.0f}"
        )
    return geometry.resampled(min(need + band, geometry.nyquist))


@dataclass
class LegData:
    """The data of a measurement on the analysis grid.

    ``splits[variant]``: list of m harmonic split maps (analysis grid half plane, masked as
    delivered); ``mask``: the apodized mask on the analysis grid; ``cl_tot[variant]``: the
    filter power (μK², ℓ-indexed); ``checksum``: hash of every input file.
    """

    geometry: HarmonicBackend
    native: HarmonicBackend
    splits: dict
    mask: np.ndarray
    cl_tot: dict
    checksum: str

    @property
    def variants(self) -> list:
        return list(self.splits)

    @property
    def n_splits(self) -> int:
        return len(next(iter(self.splits.values())))

    def w(self, n: int) -> float:
        """w_n of the mask (docs/conventions.md)."""
        return self.geometry.wn(self.mask, n)


def _check_finite(arr, path):
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{path} contains NaN or inf")


def read_leg_data(
    ilc_dir, variants, mask_path, lmax: float, Lmax: float, band: float, n_splits: int | None = None
) -> LegData:
    """Read, check and crop the ILC split maps of ``variants`` and the mask (module doc).

    Raises ValueError naming the offending file for: a missing variant or split, maps of
    different geometry, NaN, a mask of another shape, outside [0, 1] or all zero, and an
    ``ilc_spectra.npz`` without the variant's ``cl_tot``.
    """
    root = Path(ilc_dir)
    if not root.is_dir():
        raise ValueError(f"ILC directory {root} does not exist")
    variants = list(dict.fromkeys(variants))
    files = {}
    for v in variants:
        vdir = root / v
        found = sorted(vdir.glob("ilc_split*.fits"), key=lambda p: int(p.stem.replace("ilc_split", "") or 0))
        if not found:
            raise ValueError(f"no ILC maps for variant {v!r} ({vdir}/ilc_split<k>.fits)")
        ks = [int(p.stem.replace("ilc_split", "")) for p in found]
        if ks != list(range(len(ks))):
            missing = sorted(set(range(max(ks) + 1)) - set(ks))
            raise ValueError(f"variant {v!r}: missing split(s) {missing} in {vdir}")
        files[v] = found
    counts = {v: len(f) for v, f in files.items()}
    if len(set(counts.values())) != 1:
        raise ValueError(f"variants have different numbers of splits: {counts}")
    m = next(iter(counts.values()))
    if n_splits is not None and m < n_splits:
        raise ValueError(f"{m} splits found in {root}, {n_splits} needed")
    spectra_path = root / "ilc_spectra.npz"
    if not spectra_path.is_file():
        raise ValueError(f"{spectra_path} does not exist (the K filter's C^tot)")
    with np.load(spectra_path, allow_pickle=False) as z:
        cl_tot = {}
        for v in variants:
            key = f"cl_tot_{v}"
            if key not in z.files:
                raise ValueError(f"{spectra_path} has no {key}")
            cl = np.asarray(z[key], dtype=float)
            _check_finite(cl, f"{spectra_path}:{key}")
            cl_tot[v] = cl
    mask_path = Path(mask_path)
    if not mask_path.is_file():
        raise ValueError(f"mask file {mask_path} does not exist")
    native, mask_native = read_map(mask_path)
    _check_finite(mask_native, mask_path)
    if mask_native.min() < 0 or mask_native.max() > 1:
        raise ValueError(f"mask {mask_path} must hold values in [0, 1]")
    if not np.any(mask_native > 0):
        raise ValueError(f"mask {mask_path} is zero everywhere")
    geom = analysis_grid(native, lmax, Lmax, band)
    splits = {}
    digest = hashlib.sha256()
    for path in (spectra_path, mask_path):
        digest.update(file_checksum(path).encode())
    for v in variants:
        splits[v] = []
        for p in files[v]:
            g, data = read_map(p)
            if not g.same_grid(native, rtol=1e-6):
                raise ValueError(
                    f"{p} has geometry {g.shape} at {g.res_arcmin}′, the mask has "
                    f"{native.shape} at {native.res_arcmin}′"
                )
            _check_finite(data, p)
            digest.update(file_checksum(p).encode())
            splits[v].append(native.transfer_harm(native.map2harm(data), geom))
    mask = _crop_map(native, mask_native, geom)
    return LegData(geom, native, splits, mask, cl_tot, digest.hexdigest()[:16])


def _crop_map(native, m, geom):
    """A smooth real map moved to another grid of the same patch (harmonic crop), clipped
    to [0, 1] (the crop's ringing is tiny for an apodized mask)."""
    if geom.shape == native.shape:
        return np.asarray(m, dtype=float)
    out = geom.harm2map(native.transfer_harm(native.map2harm(m), geom))
    return np.clip(out, 0.0, 1.0)
