"""Kinetic SZ: the modulated patchy (reionization) field and late-time kSZ.

Patchy kSZ (``docs/simulator.md``, "Patchy kSZ"): T(x) = g(x) · sqrt(1 + τ(x)), with g a Gaussian field of
power C_l^{pkSZ} and τ a large-scale Gaussian field of power C_L^{ττ}. Locally the
small-scale power is (1 + τ) C_l^{pkSZ}, so the K estimator (unit response to such a
modulation) has ⟨K_L⟩|τ = τ_L for L ≪ l and C_L^{KK} ≈ C_L^{ττ}. Where 1 + τ < 0 (a
> several-σ event for the small τ of interest) the square root is clipped at zero; the
fraction of clipped pixels is returned.

Spectra are ℓ-indexed raw C_ℓ in μK_CMB² (kSZ) or dimensionless (ττ). The parametric
shapes here are stand-ins until the theory templates (issue: theory) provide physical
ones; any ℓ-indexed array can be passed instead.

Published levels used as defaults (all at ℓ = 3000, D_ℓ = ℓ(ℓ+1)C_ℓ/2π):
* total kSZ D_3000 ≈ 3.0 μK² (Reichardt et al. 2021, ApJ 908, 199: 3.0 ± 1.0 μK²);
* late-time (z ≲ 3, "homogeneous") kSZ D_3000 ≈ 2 μK² (the level asked for in issue 3;
  post-reionization kSZ templates in the literature are of this order), so the patchy
  default is D_3000 = 1.0 μK² (for comparison, the Battaglia et al. 2013 scaling
  2.03[(1+z_re)/11 − 0.12](Δz/1.05)^0.51 μK² gives ≈ 1.2 μK² at z_re = 7, Δz = 1.05).
"""

from __future__ import annotations

import numpy as np

from ..flatsky import FlatSkyGeometry

__all__ = [
    "d_to_cl",
    "pksz_spectrum",
    "late_ksz_spectrum",
    "cltautau_model",
    "patchy_ksz",
    "modulate",
]


def d_to_cl(ell: np.ndarray, d_ell: np.ndarray) -> np.ndarray:
    """C_ℓ = 2π D_ℓ / (ℓ(ℓ+1)), zero at ℓ = 0."""
    ell = np.asarray(ell, dtype=float)
    out = np.zeros_like(ell)
    nz = ell > 0
    out[nz] = 2 * np.pi * np.asarray(d_ell, dtype=float)[nz] / (ell[nz] * (ell[nz] + 1))
    return out


def _check_pos(value, name):
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be ≥ 0 and finite, got {value!r}")


def pksz_spectrum(lmax: int, d3000: float = 1.0, l_peak: float = 2000.0,
                  rise: float = 1.0, fall: float = 0.3) -> np.ndarray:
    """Parametric patchy-kSZ C_ℓ (μK²): D_ℓ ∝ (ℓ/ℓ_p)^rise / (1 + (ℓ/ℓ_p)^(rise+fall)).

    Rises ∝ ℓ^rise on large scales and falls ∝ ℓ^−fall beyond ℓ_p (the broad bump of
    reionization-kSZ spectra, e.g. Battaglia et al. 2013, Alvarez 2016); normalised to
    D_3000 = ``d3000``.
    """
    _check_pos(d3000, "d3000")
    if l_peak <= 0:
        raise ValueError(f"l_peak must be > 0, got {l_peak}")
    ell = np.arange(int(lmax) + 1, dtype=float)

    def shape(x):
        return (x / l_peak) ** rise / (1 + (x / l_peak) ** (rise + fall))

    return d_to_cl(ell, d3000 * shape(ell) / shape(3000.0))


def late_ksz_spectrum(lmax: int, d3000: float = 2.0, slope: float = 0.0) -> np.ndarray:
    """Late-time kSZ C_ℓ (μK²) with D_ℓ = D_3000 (ℓ/3000)^slope (nearly flat, Shaw 2012)."""
    _check_pos(d3000, "d3000")
    ell = np.arange(int(lmax) + 1, dtype=float)
    return d_to_cl(ell, d3000 * (np.maximum(ell, 1) / 3000.0) ** slope)


def cltautau_model(lmax: int, amplitude: float = 1e-7, l_c: float = 300.0,
                   slope: float = 2.0) -> np.ndarray:
    """Parametric C_L^ττ = A / (1 + (L/L_c)^slope), zero at L = 0 (dimensionless).

    A placeholder shape (flat on large scales, falling beyond the velocity coherence
    scale L_c); the theory module supplies physical C_L^KK templates.
    """
    _check_pos(amplitude, "amplitude")
    if l_c <= 0:
        raise ValueError(f"l_c must be > 0, got {l_c}")
    ell = np.arange(int(lmax) + 1, dtype=float)
    out = amplitude / (1 + (ell / l_c) ** slope)
    out[0] = 0.0
    return out


def modulate(g_map: np.ndarray, tau_map: np.ndarray) -> np.ndarray:
    """The modulated field g·sqrt(1 + τ) in real space, the root clipped at 0 where 1 + τ < 0
    (the one definition of the patchy-kSZ modulation, used by the simulator and by the
    measurement's injections)."""
    return g_map * np.sqrt(np.maximum(1.0 + tau_map, 0.0))


def patchy_ksz(geometry: FlatSkyGeometry, cl_pksz, cl_tautau, rng_g: np.random.Generator,
               rng_tau: np.random.Generator):
    """Modulated kSZ field T = g sqrt(1 + τ) on any harmonic backend (flat grid or sphere).

    Returns ``(t_harm, tau_harm, clipped_fraction)``: the harmonic kSZ field (μK · sr), the
    harmonic τ field (sr) and the fraction of pixels where 1 + τ < 0 was clipped.
    """
    g = geometry.harm2map(geometry.gaussian_harm(cl_pksz, rng_g, "cl_pksz"))
    tau_harm = geometry.gaussian_harm(cl_tautau, rng_tau, "cl_tautau")
    tau = geometry.harm2map(tau_harm)
    clipped = float(np.mean(1.0 + tau < 0))
    return geometry.map2harm(modulate(g, tau)), tau_harm, clipped
