"""Instrument presets: one definition of channels, beams, noise and splits.

A neutral module (it imports only :mod:`ksztri_infer.flatsky` and :mod:`ksztri_infer.seds`):
the simulator, the preprocessing and the forecasts all read it. Each channel has a band centre (GHz),
a Gaussian beam FWHM (arcmin), the white noise level of the coadd of all splits
(μK_CMB·arcmin), an atmospheric 1/f term N_ℓ = w²[1 + (ℓ/ℓ_knee)^α], and whether its
splits are independent (ground-based arrays) or the same map in every split (Planck:
``shared_splits=True``). With m independent splits each split has noise w·sqrt(m).

Numbers and sources (approximate where stated; every value is a preset, not a constant):

``act_dr6_like`` — ACT DR6 f090/f150 as in the ACT DR6 kSZ-trispectrum analysis (97 and 149 GHz
  effective centres, FWHM 2.2′ and 1.5′, coadd white levels 12.4 and 16.3 μK·arcmin,
  4 splits, Fourier-mode mask |ℓx| < 90, |ℓy| < 50). Atmospheric knees ℓ_knee = 2000 (f090)
  and 3000 (f150) with α = −3.5 are our approximation of the shape of ACT temperature noise
  (cf. Atkins et al. 2023); configurable. Inhomogeneous depth from a smooth hit map.
  Planck NPIPE-like 217/353/545 GHz (no splits): effective beams 5.02′, 4.94′, 4.83′
  (Planck 2015 VII, 2018 I); white sensitivities 0.78 μK_CMB·deg (217), 2.56 μK_CMB·deg (353)
  and 0.78 kJy sr⁻¹·deg (545) (the Planck 2018 I sensitivity table, quoted from memory:
  check before citing), i.e. 46.8 and 153.6 μK·arcmin and
  46.8 kJy sr⁻¹·arcmin, the last converted to μK_CMB with dB/dT at 545 GHz (≈ 806 μK·arcmin).
``so_baseline`` / ``so_goal`` — Simons Observatory LAT (Ade et al. 2019, JCAP 02, 056,
  Table 1): 27/39/93/145/225/280 GHz, FWHM 7.4/5.1/2.2/1.4/1.0/0.9′, white levels
  71/36/8.0/10/22/54 (baseline) and 52/27/5.8/6.3/15/37 (goal) μK·arcmin; ℓ_knee = 1000,
  α = −3.5 (their temperature 1/f model, here as a relative term).
``s4_wide`` — CMB-S4 wide-field LAT (CMB-S4 Reference Design / Abazajian et al. 2019,
  approximate): 20/27/39/93/145/225/278 GHz, FWHM 11.0/8.4/5.8/2.5/1.6/1.1/1.0′, white
  levels ≈ 37/21.5/11.9/1.9/2.1/6.9/16.8 μK·arcmin; ℓ_knee = 1000, α = −3.5.
``spt3g_like`` — SPT-3G main field (Bender et al. 2018; Sobrin et al. 2022, approximate):
  95/150/220 GHz, FWHM 1.6/1.2/1.1′, 3.0/2.2/8.8 μK·arcmin; ℓ_knee = 1200, α = −3.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from .flatsky.geometry import ARCMIN
from .seds import uk_per_jy_sr

__all__ = ["Channel", "Instrument", "PRESETS", "get_instrument", "preset_names",
           "jy_sr_arcmin_to_uk_arcmin", "noise_spectrum"]


def noise_spectrum(lmax: int, white_uk_arcmin: float, lknee: float = 0.0,
                   alpha: float = 0.0, lmin_1f: float = 30.0) -> np.ndarray:
    """N_ℓ (μK² sr, ℓ-indexed) of white noise plus a 1/f term: w² [1 + (ℓ/ℓ_knee)^α].

    ``lmin_1f`` caps the 1/f divergence at low ℓ; ℓ_knee = 0 or α = 0 switches it off.
    """
    if not np.isfinite(white_uk_arcmin) or white_uk_arcmin < 0:
        raise ValueError(f"white_uk_arcmin must be ≥ 0, got {white_uk_arcmin!r}")
    if lknee < 0:
        raise ValueError(f"lknee must be ≥ 0, got {lknee!r}")
    if alpha > 0:
        raise ValueError(f"alpha (1/f slope) must be ≤ 0, got {alpha!r}")
    ell = np.arange(int(lmax) + 1, dtype=float)
    nl = np.full(ell.size, (white_uk_arcmin * ARCMIN) ** 2)
    if lknee > 0 and alpha != 0:
        nl *= 1.0 + (np.maximum(ell, lmin_1f) / lknee) ** alpha
    nl[0] = 0.0
    return nl


def jy_sr_arcmin_to_uk_arcmin(value_jy_sr_arcmin: float, nu_ghz: float) -> float:
    """Convert a noise level in Jy sr⁻¹·arcmin to μK_CMB·arcmin at ``nu_ghz``."""
    return float(value_jy_sr_arcmin * uk_per_jy_sr(nu_ghz))


@dataclass(frozen=True)
class Channel:
    """One frequency channel. Angles in arcmin, noise in μK_CMB·arcmin (coadd)."""

    name: str
    freq_ghz: float
    fwhm_arcmin: float
    noise_uk_arcmin: float
    lknee: float = 0.0
    alpha: float = 0.0
    shared_splits: bool = False
    inhomogeneous: bool = False

    def __post_init__(self):
        for key in ("freq_ghz", "fwhm_arcmin"):
            v = getattr(self, key)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"channel {self.name}: {key} must be > 0, got {v!r}")
        if not np.isfinite(self.noise_uk_arcmin) or self.noise_uk_arcmin < 0:
            raise ValueError(
                f"channel {self.name}: noise_uk_arcmin must be ≥ 0, got {self.noise_uk_arcmin!r}")
        if self.lknee < 0:
            raise ValueError(f"channel {self.name}: lknee must be ≥ 0, got {self.lknee!r}")
        if self.alpha > 0:
            raise ValueError(f"channel {self.name}: alpha must be ≤ 0, got {self.alpha!r}")

    def split_noise_uk_arcmin(self, n_splits: int) -> float:
        """White level of one split: coadd × sqrt(m) for independent splits."""
        return self.noise_uk_arcmin * (1.0 if self.shared_splits else np.sqrt(n_splits))

    def noise_spectrum(self, lmax: int, n_splits: int = 1, per_split: bool = False):
        """N_ℓ (μK² sr) of the coadd, or of one split with ``per_split``."""
        w = self.split_noise_uk_arcmin(n_splits) if per_split else self.noise_uk_arcmin
        return noise_spectrum(lmax, w, self.lknee, self.alpha)


@dataclass(frozen=True)
class Instrument:
    """A set of channels observed in ``n_splits`` splits, with an optional Fourier mask."""

    name: str
    channels: tuple
    n_splits: int = 4
    fourier_mask: tuple | None = None  # (lx_cut, ly_cut)
    hit_scatter: float = 0.3
    hit_ell_scale: float = 100.0
    reference: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.n_splits < 1:
            raise ValueError(f"n_splits must be ≥ 1, got {self.n_splits}")
        names = [c.name for c in self.channels]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate channel names in {names}")

    def channel(self, name: str) -> Channel:
        for c in self.channels:
            if c.name == name:
                return c
        raise ValueError(f"unknown channel {name!r}; {self.name} has {self.channel_names}")

    @property
    def channel_names(self) -> list:
        return [c.name for c in self.channels]

    def select(self, names) -> Instrument:
        return replace(self, channels=tuple(self.channel(n) for n in names))

    def with_overrides(self, overrides: dict) -> Instrument:
        """Copy with per-channel field overrides ``{channel: {field: value}}``."""
        chans = []
        for c in self.channels:
            o = dict(overrides.get(c.name, {}))
            chans.append(replace(c, **o) if o else c)
        unknown = set(overrides) - set(self.channel_names)
        if unknown:
            raise ValueError(f"overrides for unknown channel(s) {sorted(unknown)}")
        return replace(self, channels=tuple(chans))


_PLANCK_545_JY = 0.78e3 * 60.0  # 0.78 kJy/sr·deg → Jy/sr·arcmin


def _planck(shared=True):
    return (
        Channel("p217", 217.0, 5.02, 0.78 * 60.0, shared_splits=shared),
        Channel("p353", 353.0, 4.94, 2.56 * 60.0, shared_splits=shared),
        Channel("p545", 545.0, 4.83, jy_sr_arcmin_to_uk_arcmin(_PLANCK_545_JY, 545.0),
                shared_splits=shared),
    )


def _lat(freqs, fwhms, noise, lknee=1000.0, alpha=-3.5, prefix="f"):
    return tuple(
        Channel(f"{prefix}{int(round(f)):03d}", float(f), float(b), float(n), lknee, alpha,
                inhomogeneous=True)
        for f, b, n in zip(freqs, fwhms, noise, strict=True)
    )


PRESETS = {
    "act_dr6_like": Instrument(
        "act_dr6_like",
        (
            Channel("f090", 97.0, 2.2, 12.4, 2000.0, -3.5, inhomogeneous=True),
            Channel("f150", 149.0, 1.5, 16.3, 3000.0, -3.5, inhomogeneous=True),
            *_planck(),
        ),
        n_splits=4,
        fourier_mask=(90.0, 50.0),
        reference="MacCrann et al. (ACT DR6 kSZ trispectrum); Planck 2018 I",
    ),
    "so_baseline": Instrument(
        "so_baseline",
        _lat([27, 39, 93, 145, 225, 280], [7.4, 5.1, 2.2, 1.4, 1.0, 0.9],
             [71, 36, 8.0, 10, 22, 54]),
        n_splits=4, fourier_mask=None, reference="Ade et al. 2019, JCAP 02, 056, Table 1",
    ),
    "so_goal": Instrument(
        "so_goal",
        _lat([27, 39, 93, 145, 225, 280], [7.4, 5.1, 2.2, 1.4, 1.0, 0.9],
             [52, 27, 5.8, 6.3, 15, 37]),
        n_splits=4, fourier_mask=None, reference="Ade et al. 2019, JCAP 02, 056, Table 1",
    ),
    "s4_wide": Instrument(
        "s4_wide",
        _lat([20, 27, 39, 93, 145, 225, 278], [11.0, 8.4, 5.8, 2.5, 1.6, 1.1, 1.0],
             [37.0, 21.5, 11.9, 1.9, 2.1, 6.9, 16.8]),
        n_splits=4, fourier_mask=None,
        reference="CMB-S4 Reference Design (Abazajian et al. 2019), approximate",
    ),
    "spt3g_like": Instrument(
        "spt3g_like",
        _lat([95, 150, 220], [1.6, 1.2, 1.1], [3.0, 2.2, 8.8], lknee=1200.0, alpha=-3.0),
        n_splits=4, fourier_mask=None,
        reference="Bender et al. 2018; Sobrin et al. 2022, approximate",
    ),
}


def preset_names() -> list:
    return sorted(PRESETS)


def get_instrument(name: str) -> Instrument:
    """A copy of the preset ``name`` (see :data:`PRESETS` and the module docstring)."""
    if name not in PRESETS:
        raise ValueError(f"unknown instrument preset {name!r}; choose from {preset_names()}")
    return copy.deepcopy(PRESETS[name])
