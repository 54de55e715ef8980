"""The measurement's inputs on the analysis grid: per-split leg maps, mask, filter power.

``ksztri ilc`` writes ``ILC/<variant>/ilc_split<k>.fits`` (beam-deconvolved ILC maps of
the *masked* splits, μK_CMB) and ``ILC/ilc_spectra.npz`` (``cl_tot_<variant>``, the power
of the coadded ILC map, used as the K filter's C^tot). The maps are read once, checked
(every split and variant present, readable, same geometry, no NaN, power in the filter
range; C^tot finite and > 0 there: ``docs/measurement.md``, "Bad input") and cropped
harmonically to the
**analysis grid**: the same patch on the smallest FFT-friendly grid whose Nyquist
multipole is at least ``lmax + Lmax/2 + band`` (``band`` leaves room for the mask's
mode coupling, see ``docs/measurement.md``, "Analysis grid"). Everything after this —
simulations, masking, filtering, K products — happens on that grid, through the
harmonic-backend protocol (``docs/harmonic_backend.md``; the FITS card ``KSZBACK`` gives the
backend, :mod:`ksztri_infer.measure.map_reader`: no card or ``'flat'``
:class:`~ksztri_infer.flatsky.geometry.FlatSkyGeometry` as before, ``'car'``
:class:`~ksztri_infer.sphere.CarGeometry`; ``docs/sphere.md``, "Measurement inputs on CAR").
"""

from __future__ import annotations

import hashlib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..flatsky.spectra import check_spectrum
from ..harmonic import HarmonicBackend
from ..readers import InputError, load_npz
from .map_reader import read_geometry, read_map

__all__ = ["LegData", "read_leg_data", "read_filter_spectra", "analysis_grid", "file_checksum",
           "MIN_POWER_FRACTION"]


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
    if not np.isfinite(band) or band < 0:
        raise ValueError(f"config key band must be finite and ≥ 0, got {band}")
    need = lmax + 0.5 * Lmax
    if geometry.nyquist < need:
        raise ValueError(
            f"the maps' Nyquist multipole {geometry.nyquist:.0f} is below lmax + Lmax/2 = {need:.0f} "
            "(config keys lmax, L_edges)"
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


#: a map's power in the filter range must exceed this fraction of its total power (an
#: all-zero or constant map has none; FFT rounding leaves ~1e-30)
MIN_POWER_FRACTION = 1e-20


def read_leg_data(
    ilc_dir, variants, mask_path, lmax: float, Lmax: float, band: float, n_splits: int | None = None,
    lmin: float | None = None, split_spectra: bool = False, kind: str = "header",
) -> LegData:
    """Read, check and crop the ILC split maps of ``variants`` and the mask (module doc).

    Every input is opened and checked before anything is computed from it; each failure is
    one :class:`~ksztri_infer.readers.InputError` naming the file (``docs/measurement.md``,
    "Bad input"): a missing variant or split, a missing, truncated or damaged file, maps
    of different geometry, NaN, a map without power in the filter range ``lmin ≤ ℓ ≤
    lmax``, a mask outside [0, 1] or all zero, an ``ilc_spectra.npz`` without the
    variant's ``cl_tot`` (or, ``split_spectra``, the per-split spectra of ``sims.kind:
    theory``) or whose C^tot is not finite, too short or not > 0 in the filter range.
    ``kind``: the maps' backend, their ``KSZBACK`` card (``header``) or forced (``flat`` /
    ``car``; :mod:`ksztri_infer.measure.map_reader`).
    """
    root = Path(ilc_dir)
    if not root.is_dir():
        raise InputError(f"ILC directory {root} does not exist")
    variants = list(dict.fromkeys(variants))
    files = _split_files(root, variants, n_splits)
    spectra_path = root / "ilc_spectra.npz"
    cl_tot = read_filter_spectra(spectra_path, variants, lmin, lmax, split_spectra)
    mask_path = Path(mask_path)
    # CAR: alms only to the analysis band-limit (capped at N − 1); flat: the FFT grid
    top = lmax + 0.5 * Lmax + band if np.isfinite(band) and band >= 0 else None  # else: analysis_grid
    native, mask_native = read_map(mask_path, what="mask", kind=kind, lmax=top)
    if mask_native.min() < 0 or mask_native.max() > 1:
        raise InputError(f"mask {mask_path} must hold values in [0, 1]")
    if not np.any(mask_native > 0):
        raise InputError(f"mask {mask_path} is zero everywhere")
    for v in variants:  # every map's header before any map is read
        for p in files[v]:
            _check_geometry(read_geometry(p, what="ILC map", kind=kind, lmax=top), native, p, mask_path)
    geom = analysis_grid(native, lmax, Lmax, band)
    splits = {}
    digest = hashlib.sha256()
    for path in (spectra_path, mask_path):
        digest.update(file_checksum(path).encode())
    for v in variants:
        splits[v] = []
        for p in files[v]:
            g, data = read_map(p, what="ILC map", kind=kind, lmax=top)
            _check_geometry(g, native, p, mask_path)
            digest.update(file_checksum(p).encode())
            # on CAR the reader's own float64 copy is weighted in place (8 B per pixel saved)
            car = getattr(native, "kernel_form", "cartesian") == "casimir"
            h = native.map2harm(data, overwrite=True) if car else native.map2harm(data)
            _check_power(native, h, lmin, lmax, p)
            splits[v].append(native.transfer_harm(h, geom))
    mask = _crop_map(native, mask_native, geom)
    return LegData(geom, native, splits, mask, cl_tot, digest.hexdigest()[:16])


def _split_files(root: Path, variants: list, n_splits: int | None) -> dict:
    """``{variant: [ILC/<variant>/ilc_split<k>.fits, k = 0 … m−1]}``, every variant with
    the same m ≥ ``n_splits`` (files not named ``ilc_split<digits>.fits`` are ignored)."""
    files = {}
    for v in variants:
        vdir = root / v
        found = {}
        for p in vdir.glob("ilc_split*.fits"):
            k = p.stem[len("ilc_split"):]
            if k.isascii() and k.isdigit():
                found[int(k)] = p
        if not found:
            raise InputError(f"no ILC maps for variant {v!r} ({vdir}/ilc_split<k>.fits)")
        ks = sorted(found)
        if ks != list(range(len(ks))):
            missing = sorted(set(range(max(ks) + 1)) - set(ks))
            raise InputError(f"variant {v!r}: missing split(s) {missing} in {vdir}")
        files[v] = [found[k] for k in ks]
    counts = {v: len(f) for v, f in files.items()}
    if len(set(counts.values())) != 1:
        raise InputError(f"variants have different numbers of splits in {root}: {counts}")
    m = next(iter(counts.values()))
    if n_splits is not None and m < n_splits:
        raise InputError(f"{m} splits found in {root}, {n_splits} needed")
    return files


def read_filter_spectra(spectra_path, variants, lmin, lmax, split_spectra: bool = False) -> dict:
    """``{variant: cl_tot_<variant>}`` of ``ilc_spectra.npz`` (the K filter's C^tot, μK²,
    ℓ-indexed), each 1D, finite, reaching ℓ = lmax and > 0 on [lmin, lmax] (``lmin``
    None: not checked); ``split_spectra``: also ``cl_tot_split_<v>`` and
    ``noise_split_<v>`` must be there (1D, finite). InputError naming the file otherwise."""
    spectra_path = Path(spectra_path)
    if not spectra_path.is_file():
        raise InputError(f"{spectra_path} does not exist (the K filter's C^tot)")
    if not zipfile.is_zipfile(spectra_path):
        raise InputError(f"ILC spectra {spectra_path} is not a readable NPZ file (no zip directory: "
                         "truncated, or not an NPZ)")
    arrays = load_npz(spectra_path, "ILC spectra")
    what = f"ILC spectra {spectra_path}"
    cl_tot = {}
    for v in variants:
        key = f"cl_tot_{v}"
        if key not in arrays:
            raise InputError(f"{spectra_path} has no {key}")
        cl_tot[v] = _spectrum(arrays[key], what, key, lmax, None if lmin is None else (lmin, lmax))
        for extra in (f"cl_tot_split_{v}", f"noise_split_{v}") if split_spectra else ():
            if extra not in arrays:
                raise InputError(f"sims.kind theory needs {extra} in {spectra_path}")
            _spectrum(arrays[extra], what, extra, None, None)
    return cl_tot


def _spectrum(a, what: str, key: str, lmax, positive_range) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "iuf" or a.size == 0:
        raise InputError(f"{what}: {key} must be a non-empty real array, got {a.dtype} of shape {a.shape}")
    try:
        return check_spectrum(a, key, lmax, positive_range=positive_range)
    except ValueError as exc:
        raise InputError(f"{what}: {exc}") from None


def _check_geometry(g, native, path, mask_path) -> None:
    if not g.same_grid(native, rtol=1e-6):
        raise InputError(
            f"{path} has geometry {g.shape} at {g.res_arcmin}′, the mask {mask_path} has "
            f"{native.shape} at {native.res_arcmin}′"
        )


def _check_power(geom, h, lmin, lmax, path) -> None:
    """InputError unless the harmonic map ``h`` has finite power on lmin ≤ |l| ≤ lmax above
    :data:`MIN_POWER_FRACTION` of its total (an all-zero map would give C^KK = 0 with a
    tiny σ)."""
    lo = 0.0 if lmin is None else lmin
    with np.errstate(over="ignore", invalid="ignore"):  # a huge map: refused below, not warned about
        power = geom.power(h)
        total = float(geom.integrate(power))
        in_range = float(geom.integrate(np.where((geom.lmap >= lo) & (geom.lmap <= lmax), power, 0.0)))
    if not (np.isfinite(total) and np.isfinite(in_range)):
        raise InputError(f"ILC map {path}: its power is not finite")
    if in_range <= MIN_POWER_FRACTION * total or in_range <= 0.0:
        raise InputError(f"ILC map {path} has no power in the filter range {lo:g} ≤ ℓ ≤ {lmax:g}"
                         + (" (all zero)" if total == 0.0 else ""))


def _crop_map(native, m, geom):
    """A smooth real map moved to another grid of the same patch (harmonic crop), clipped
    to [0, 1] (the crop's ringing is tiny for an apodized mask)."""
    if geom.shape == native.shape:
        return np.asarray(m, dtype=float)
    out = geom.harm2map(native.transfer_harm(native.map2harm(m), geom))
    return np.clip(out, 0.0, 1.0)
