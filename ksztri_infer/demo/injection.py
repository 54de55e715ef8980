"""The demo's patchy-kSZ injection: a sky whose C_L^KK is A × the fiducial template.

``--injection A`` makes the sky's patchy kSZ a field g·sqrt(1+τ) whose C_L^KK in the
measurement's normalisation is A times the fiducial template. τ is kept small (rms ≈
:data:`~ksztri_infer.demo.presets.TAU_RMS`) and the patchy-kSZ power is raised instead:
K̂ responds as (C^pkSZ_sky / C^pkSZ_filter) τ, so C^KK = b² C^ττ with b the power ratio.
A detectable injection on a 400 deg² patch needs b of several tens (the physical signal
is far below the noise of one such patch, as it is for ACT DR6): the demo says so in its
summary (``docs/demo.md``, "Injection"). Spectra in μK² (C^pkSZ) and dimensionless (C^ττ),
ℓ-indexed from 0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .presets import TAU_RMS

__all__ = ["injection_files"]


def injection_files(out: Path, amplitude: float, lmax: int) -> tuple[dict, float]:
    """Write ``pksz_cl.npz`` and ``tautau_cl.npz`` under ``out``; return the sky config
    overrides for an injected C^KK = ``amplitude`` × fiducial, and the power ratio b."""
    from ..measure.pipeline import fiducial_clkk
    from ..theory.filters import filter_pksz

    out.mkdir(parents=True, exist_ok=True)
    ell = np.arange(lmax + 1, dtype=float)
    u2 = filter_pksz("fiducial", lmax)
    shape = fiducial_clkk(lmax + 1, l_top=1500)
    # rms τ for C^ττ = shape on a 1-sr-normalised sky: Σ_L (2L+1)/(4π) C_L
    var = float(np.sum((2 * ell + 1) / (4 * np.pi) * shape))
    kappa = TAU_RMS**2 / var
    b = np.sqrt(amplitude / kappa)
    np.savez(out / "pksz_cl.npz", cl=b * u2)
    np.savez(out / "tautau_cl.npz", cl=kappa * shape)
    d3000 = float(b * u2[3000] * 3000 * 3001 / (2 * np.pi))
    return {
        "components": {
            "patchy_ksz": {
                "enabled": True,
                "d3000": d3000,
                "cl_file": str(out / "pksz_cl.npz"),
                "tautau": {"cl_file": str(out / "tautau_cl.npz")},
            }
        }
    }, b
