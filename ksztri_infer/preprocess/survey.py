"""Survey inputs as ACT DR6 ships them, for the ILC.

Method: ``docs/sphere.md``, "Survey inputs on the sphere"; keys: ``docs/preprocess.md``, "Survey inputs".

The ILC config's ``survey`` section (:data:`SURVEY_SCHEMA`), every path relative to the
split-map folder unless absolute:

* ``ivar``: ``{channel: template}`` of per-split inverse-variance maps (1/μK² per pixel,
  ACT's ``*_ivar.fits``), the template holding ``{k}`` (the split): the channel's coadd is
  the inverse-variance weighted mean c = Σ_k ivar_k T_k / Σ_k ivar_k (0 where Σ ivar = 0),
  whose noise variance per pixel is 1/Σ_k ivar_k; channels not named are coadded with
  equal weights, as before;
* ``beam_files``: ``{channel: file}`` of beam transfer functions, two columns ℓ, B_ℓ
  (ACT's text files; ℓ from 0, increasing; linearly interpolated to integer ℓ and
  normalised to B_0 = 1), replacing the Gaussian beam of the FITS card / preset;
* ``pixel_window``: the channels whose maps carry the CAR pixel window (ACT's map-maker
  output): deconvolved when each split map is read (:func:`ksztri_infer.sphere.survey.
  deconvolve_pixel_window`); maps made by a harmonic synthesis (the simulator, Planck
  reprojected by :func:`healpix_to_car_uk`) carry none.

Absent keys leave the ILC exactly as it was. Every file is opened and checked before any
work (one :class:`~ksztri_infer.readers.InputError` naming the file or key).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import ConfigError, Field, as_dict
from ..readers import InputError
from ..seds import uk_per_jy_sr
from .map_files import check_map_data, read_map_file

__all__ = ["SURVEY_SCHEMA", "check_survey_config", "read_beam_file", "ivar_coadd", "SurveySplitMaps",
           "with_survey", "recorded_config", "map_unit_to_uk_cmb", "healpix_to_car_uk", "galactic_mask"]

SURVEY_SCHEMA = {
    "ivar": Field(dict, default={}, doc="per-channel path template with {k} of per-split ivar maps"),
    "beam_files": Field(dict, default={}, doc="per-channel two-column (ℓ, B_ℓ) beam file"),
    "pixel_window": Field(list, default=[], doc="channels whose maps carry the CAR pixel window"),
}

#: map units a HEALPix (Planck) file may declare (TUNIT card), as μK_CMB per unit
_K_UNITS = {"K_CMB": 1e6, "KCMB": 1e6, "K": 1e6, "MK_CMB": 1e3, "UK_CMB": 1.0, "UK": 1.0}


def check_survey_config(survey) -> None:
    """ConfigError naming the key unless every ``survey.ivar`` template is a string with
    ``{k}``, every ``survey.beam_files`` entry a string, every ``survey.pixel_window``
    entry a channel name."""
    for name, t in survey.ivar.items():
        if not isinstance(t, str) or "{k}" not in t:
            raise ConfigError(f"config key survey.ivar.{name} must be a path template with {{k}}, got {t!r}")
        try:
            t.format(k=0)
        except (KeyError, IndexError, ValueError) as exc:
            raise ConfigError(f"config key survey.ivar.{name}: {t!r} may use only {{k}}") from exc
    for name, p in survey.beam_files.items():
        if not isinstance(p, str) or not p:
            raise ConfigError(f"config key survey.beam_files.{name} must be a file path, got {p!r}")
    for name in survey.pixel_window:
        if not isinstance(name, str):
            raise ConfigError(f"config key survey.pixel_window must list channel names, got {name!r}")


def read_beam_file(path, nell: int) -> np.ndarray:
    """B_ℓ at ℓ = 0 … nell − 1 from a two-column text file (ℓ, B_ℓ; more columns ignored;
    ``#`` comments): ℓ from 0, strictly increasing, reaching nell − 1, B finite with
    B_0 > 0; linearly interpolated to integer ℓ and divided by B_0."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"beam file {path} does not exist")
    try:
        t = np.loadtxt(path, ndmin=2, dtype=float)
    except (OSError, ValueError) as exc:
        raise InputError(f"beam file {path} is not a table of numbers ({' '.join(str(exc).split())[:120]})") \
            from exc
    if t.shape[1] < 2 or t.shape[0] < 2:
        raise InputError(f"beam file {path}: expected two columns ℓ, B_ℓ, got shape {t.shape}")
    ell, b = t[:, 0], t[:, 1]
    if not (np.all(np.isfinite(t[:, :2])) and ell[0] == 0 and np.all(np.diff(ell) > 0)):
        raise InputError(f"beam file {path}: ℓ must start at 0 and increase, B_ℓ be finite")
    if ell[-1] < nell - 1:
        raise InputError(f"beam file {path} ends at ℓ = {ell[-1]:g}, below the ILC's lmax + 1 = {nell - 1}")
    if not b[0] > 0:
        raise InputError(f"beam file {path}: B_0 = {b[0]:g} must be > 0")
    return np.interp(np.arange(nell), ell, b) / b[0]


def ivar_coadd(maps, ivars) -> tuple[np.ndarray, np.ndarray]:
    """(c, Σ_k ivar_k): the inverse-variance weighted mean c = Σ_k ivar_k T_k / Σ_k ivar_k of
    split maps ``maps`` (μK) with ``ivars`` (1/μK² per pixel), 0 where Σ_k ivar_k = 0."""
    num = sum(np.asarray(i, float) * np.asarray(m, float) for m, i in zip(maps, ivars))
    den = sum(np.asarray(i, float) for i in ivars)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0), den


class SurveySplitMaps:
    """A split-map set (:class:`~.splitmaps.SplitMapSet`, :class:`~.splitmaps.ArraySplitMaps`)
    with its ``survey`` inputs: ``read`` deconvolves the pixel window of the channels in
    ``survey.pixel_window``; ``ivar(channel, k)`` (None without) and ``beam(channel, nell)``
    (None without) read the files. Every file is checked on construction."""

    def __init__(self, base, survey):
        self.base, self.survey = base, survey
        check_survey_config(survey)
        for key in ("ivar", "beam_files", "pixel_window"):
            unknown = sorted(set(getattr(survey, key)) - set(base.channels))
            if unknown:
                raise ConfigError(f"config key survey.{key} names channel(s) {unknown} not among the maps "
                                  f"{sorted(base.channels)}")
        for name in survey.ivar:
            for k in range(base.n_splits):
                self.ivar(name, k)
        for name in survey.beam_files:
            read_beam_file(self._path(survey.beam_files[name]), 2)

    def __getattr__(self, name):  # geometry, channels, n_splits, headers, root, mask, describe
        attr = getattr(self.base, name)  # AttributeError as the base's (hasattr: select)
        if name == "select":  # the selected maps with the same survey inputs
            return lambda channels: SurveySplitMaps(attr(channels), self.survey)
        return attr

    def _path(self, p) -> Path:
        p = Path(p)
        root = getattr(self.base, "root", None)
        return p if p.is_absolute() or root is None else Path(root) / p

    def read(self, channel: str, k: int) -> np.ndarray:
        m = self.base.read(channel, k)
        if channel in self.survey.pixel_window:
            from ..sphere.survey import deconvolve_pixel_window

            m = deconvolve_pixel_window(m, -1.0)
        return m

    def has_ivar(self, channel: str) -> bool:
        """Whether ``channel`` has ivar maps (``survey.ivar``)."""
        return channel in self.survey.ivar

    def ivar(self, channel: str, k: int):
        """The ivar map of split ``k`` of ``channel`` (1/μK² per pixel), None without: a
        finite map ≥ 0 of the maps' geometry, not zero everywhere."""
        if channel not in self.survey.ivar:
            return None
        path = self._path(self.survey.ivar[channel].format(k=k))
        if not path.is_file():
            raise InputError(f"ivar map {path} (config key survey.ivar.{channel}) does not exist")
        _, iv, _ = read_map_file(path, "ivar map", getattr(self.base, "kind", "header"))
        check_map_data(iv, path, "ivar map", constant_ok=True)
        if iv.shape != tuple(self.base.geometry.shape):
            raise InputError(f"ivar map {path} has shape {iv.shape}, "
                             f"the maps have {tuple(self.base.geometry.shape)}")
        if iv.min() < 0 or not np.any(iv > 0):
            raise InputError(f"ivar map {path} must be ≥ 0 and not zero everywhere")
        return iv

    def beam(self, channel: str, nell: int):
        """B_ℓ (ℓ < ``nell``) of ``channel`` from its beam file, None without."""
        if channel not in self.survey.beam_files:
            return None
        return read_beam_file(self._path(self.survey.beam_files[channel]), nell)


def with_survey(split_set, survey):
    """``split_set`` itself when the ``survey`` section is empty (the ILC as before), else a
    :class:`SurveySplitMaps` over it (idempotent)."""
    if isinstance(split_set, SurveySplitMaps) or not (survey.ivar or survey.beam_files
                                                      or survey.pixel_window):
        return split_set
    return SurveySplitMaps(split_set, survey)


def recorded_config(cfg) -> dict:
    """The ILC config as ``ilc.json`` records it: :func:`~ksztri_infer.config.as_dict`,
    without the ``survey`` section when it is empty (records as before it existed; reading
    one back fills the defaults)."""
    out = as_dict(cfg)
    if not any(out.get("survey", {}).values()):
        out.pop("survey", None)
    return out


def map_unit_to_uk_cmb(unit: str, freq_ghz: float) -> float:
    """μK_CMB per map unit: K_CMB (Planck LFI/HFI ≤ 353 GHz) → 1e6, μK_CMB → 1; MJy/sr (545,
    857 GHz) → 1e6 × μK_CMB per Jy/sr at ``freq_ghz`` (:func:`ksztri_infer.seds.uk_per_jy_sr`,
    the delta-bandpass dB/dT at the band's reference frequency; ``docs/sphere.md``)."""
    u = unit.strip().upper().replace(" ", "")
    if u in ("MJY/SR", "MJYSR-1", "MJY/SR-1"):
        return float(1e6 * uk_per_jy_sr(freq_ghz))
    if u in _K_UNITS:
        return _K_UNITS[u]
    raise ValueError(f"unknown map unit {unit!r}; use K_CMB, uK_CMB or MJy/sr")


def healpix_to_car_uk(path, geometry, freq_ghz: float, unit: str | None = None, field: int = 0,
                      rot: str | None = "gal,equ", pixwin_datapath=None,
                      uk_per_unit: float | None = None) -> np.ndarray:
    """A HEALPix frequency map (Planck, Galactic coordinates) as a CAR map in μK_CMB on
    ``geometry``: column ``field`` read, its unit (``unit``, or the file's TUNITn card)
    converted (:func:`map_unit_to_uk_cmb`), reprojected through alms
    (:func:`ksztri_infer.sphere.survey.healpix_map_to_car`), the HEALPix pixel window of
    healpy's table in ``pixwin_datapath`` (healpy-data's folder) divided out; None: kept
    (then put it into the channel's beam file, ``survey.beam_files``). ``uk_per_unit``
    replaces the unit conversion (e.g. a bandpass-integrated coefficient: the delta-bandpass
    dB/dT at 857 GHz is far from Planck's, ``docs/sphere.md``)."""
    from ..readers import read_fits_hdu
    from ..sphere.healpix import read_healpix_map
    from ..sphere.survey import healpix_map_to_car

    m, nside = read_healpix_map(path, field, "HEALPix map")
    pixwin = None
    if pixwin_datapath is not None:
        import healpy

        try:
            pixwin = healpy.pixwin(nside, lmax=3 * nside - 1, datapath=str(pixwin_datapath))
        except (OSError, ValueError) as exc:
            raise InputError(f"HEALPix pixel window of nside {nside} in {pixwin_datapath}: "
                             f"{' '.join(str(exc).split())[:160]}") from exc
    if unit is None and uk_per_unit is None:
        _, header = read_fits_hdu(path, 1, "HEALPix map", header_only=True)
        unit = header.get(f"TUNIT{field + 1}")
        if unit is None:
            raise InputError(f"HEALPix map {path}: no TUNIT{field + 1} card; give its unit")
    if uk_per_unit is not None:
        if not (np.isfinite(uk_per_unit) and uk_per_unit > 0):
            raise ValueError(f"the unit conversion must be a number > 0 μK_CMB per unit, got {uk_per_unit}")
        scale = float(uk_per_unit)
    else:
        try:
            scale = map_unit_to_uk_cmb(str(unit), freq_ghz)
        except ValueError as exc:
            raise InputError(f"HEALPix map {path}: {exc}") from exc
    return healpix_map_to_car(m, geometry, rot=rot, pixwin=pixwin, scale=scale)


def galactic_mask(path, geometry, apod_deg: float = 3.0, field: int = 0) -> np.ndarray:
    """The apodized equatorial CAR mask of a HEALPix Galactic mask file (column ``field``;
    Planck's ``HFI_Mask_GalPlane`` file: GAL060 is field 2), cosine taper ``apod_deg``
    degrees (:func:`ksztri_infer.sphere.survey.galactic_mask_car`)."""
    from ..sphere.healpix import read_healpix_map
    from ..sphere.survey import galactic_mask_car

    if not (np.isfinite(apod_deg) and apod_deg >= 0):
        raise ValueError(f"the apodization width must be ≥ 0 degrees, got {apod_deg}")
    m, _ = read_healpix_map(path, field, "Galactic mask")
    if m.min() < 0 or m.max() > 1:
        raise InputError(f"Galactic mask {path} must hold values in [0, 1]")
    return galactic_mask_car(m, geometry, apod_deg)
