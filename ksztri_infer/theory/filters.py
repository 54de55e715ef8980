"""Analytic ACT-DR6-like total power and the default K filter for templates.

C^tot_ℓ = lensed CMB (CAMB, shipped table) + foreground residual power + white noise
deconvolved by a Gaussian beam, all in μK² (raw C_ℓ, ℓ-indexed from 0). Foregrounds are
set by their D_3000 [μK²] and a power-law ℓ shape in D_ℓ:

=============  ==========  =================  ==============================================
component      D_3000      D_ℓ ∝              note
=============  ==========  =================  ==============================================
tSZ            2.5         (ℓ/3000)^0         ILC-residual level at ~150 GHz
CIB Poisson    4.5         (ℓ/3000)^2         shot noise (flat C_ℓ)
CIB clustered  2.0         (ℓ/3000)^0.8
radio          1.0         (ℓ/3000)^2         after masking S/N > 4 sources
kSZ            model       model              the fiducial patchy + late-time kSZ
=============  ==========  =================  ==============================================

so that D_3000 ≈ 10 + kSZ ≈ 14 μK² in total, the ACT-DR6 ILC level. Noise: white
Δ_T = 10 μK-arcmin with a 1.5′ FWHM beam deconvolved, N_ℓ = Δ_T² / B_ℓ². These are presets
for an analytic stand-in, to be replaced by the measured C^tot of an analysis (the
filter's role: ``docs/theory.md``, "The K statistic").
"""

from __future__ import annotations

import numpy as np

from ..flatsky.geometry import ARCMIN
from ..flatsky.spectra import gaussian_beam
from .cosmology import Cosmology, default_cosmology
from .pksz import dl_to_cl

__all__ = ["ACT_DR6_FOREGROUNDS", "act_dr6_like_cltot", "white_noise", "filter_pksz"]



# name -> (D_3000 [μK²], slope of D_ℓ)
ACT_DR6_FOREGROUNDS = {
    "tsz": (2.5, 0.0),
    "cib_poisson": (4.5, 2.0),
    "cib_clustered": (2.0, 0.8),
    "radio": (1.0, 2.0),
}


def white_noise(lmax: int, noise_uk_arcmin: float, beam_fwhm_arcmin: float) -> np.ndarray:
    """Beam-deconvolved white noise N_ℓ = (Δ_T [μK rad])² / B_ℓ² [μK²], ℓ = 0..lmax."""
    if not noise_uk_arcmin >= 0:
        raise ValueError(f"noise_uk_arcmin must be ≥ 0, got {noise_uk_arcmin!r}")
    b = gaussian_beam(beam_fwhm_arcmin, lmax)
    return (noise_uk_arcmin * ARCMIN) ** 2 / b**2


def act_dr6_like_cltot(lmax: int, cl_ksz=None, noise_uk_arcmin: float = 10.0,
                       beam_fwhm_arcmin: float = 1.5, foregrounds: dict | None = None,
                       cosmo: Cosmology | None = None, components: bool = False):
    """Analytic ACT-DR6-like C^tot_ℓ [μK²] for ℓ = 0..lmax (module doc).

    ``cl_ksz``: ℓ-indexed kSZ C_ℓ to include (None: none). ``foregrounds``: dict name →
    (D_3000, slope) overriding :data:`ACT_DR6_FOREGROUNDS`. ``components=True`` returns a
    dict of the parts as well.
    """
    lmax = int(lmax)
    cosmo = default_cosmology() if cosmo is None else cosmo
    cmb = cosmo.cmb_tt_lensed()
    if cmb.size < lmax + 1:
        raise ValueError(f"lmax = {lmax} exceeds the CMB table's ℓ_max = {cmb.size - 1}")
    ell = np.arange(lmax + 1, dtype=float)
    parts = {"cmb": cmb[: lmax + 1].copy()}
    fg = dict(ACT_DR6_FOREGROUNDS if foregrounds is None else foregrounds)
    for name, val in fg.items():
        try:
            d3000, slope = (float(v) for v in val)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"foreground {name!r} must be (D_3000, slope), got {val!r}") from exc
        parts[name] = dl_to_cl(ell, d3000 * (np.maximum(ell, 1.0) / 3000.0) ** slope)
    if cl_ksz is not None:
        k = np.asarray(cl_ksz, dtype=float)
        if k.shape != (lmax + 1,):
            raise ValueError(f"cl_ksz must have shape ({lmax + 1},), got {k.shape}")
        parts["ksz"] = k
    parts["noise"] = white_noise(lmax, noise_uk_arcmin, beam_fwhm_arcmin)
    tot = np.sum(list(parts.values()), axis=0)
    tot[0] = tot[1]
    return (tot, parts) if components else tot


def filter_pksz(kind: str, lmax: int) -> np.ndarray:
    """C^pkSZ_ℓ (μK², ℓ ≤ lmax) of the filter u = sqrt(C^pkSZ): the theory fiducial
    (extended beyond its table at constant D_ℓ) or a flat D_ℓ = 1 μK²."""
    ell = np.arange(lmax + 1, dtype=float)
    dfac = np.maximum(ell * (ell + 1), 1.0) / (2 * np.pi)
    if kind == "flat":
        out = 1.0 / dfac
    else:
        from .templates import KSZTemplateModel

        fid = KSZTemplateModel().cl_pksz_fiducial
        n = min(fid.size, lmax + 1)
        out = np.empty(lmax + 1)
        out[:n] = fid[:n]
        if n < lmax + 1:
            out[n:] = fid[n - 1] * dfac[n - 1] / dfac[n:]
    out[0] = 0.0
    return out
