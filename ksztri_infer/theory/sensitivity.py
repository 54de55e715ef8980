"""Log-derivatives of C^pkSZ_3000 and C_L^KK with respect to z_mid and Δz.

d ln X / d ln θ by central differences in ln θ (step ``h``, default 2 %), holding the
filter (and so the normalisation) fixed, as a measurement would. Δz is in the model's
``dz_convention``; at fixed asymmetry the log-derivative is the same in every convention
(the conventions differ by a constant factor, ``docs/theory.md``, "Durations").
"""

from __future__ import annotations

import numpy as np

from .template_model import KSZTemplateModel

__all__ = ["log_derivatives"]


def log_derivatives(model: KSZTemplateModel, z_mid: float, dz: float, L=None, a_z: float = 1.0,
                    h: float = 0.02) -> dict:
    """Dict with d ln C^KK / d ln (z_mid, Δz) (arrays over L) and the same for D_3000.

    ``L``: multipoles (unbinned C^KK) or None for the model's L bins (binned C^KK, as
    the grid stores it)."""
    if L is not None:
        L = np.atleast_1d(np.asarray(L, dtype=float))

    def both(zm, d):
        m = model.pksz_model(zm, d, a_z)
        kk = (model.clkk_reion(zm, d, a_z) if L is None
              else model.clkk_at(L, zm, d, a_z))
        return kk, m.d3000()

    out = {"L": model.L_centers if L is None else L}
    for name, (fp, fm) in {
        "z_mid": ((z_mid * np.exp(h), dz), (z_mid * np.exp(-h), dz)),
        "dz": ((z_mid, dz * np.exp(h)), (z_mid, dz * np.exp(-h))),
    }.items():
        (kp, dp), (km, dm) = both(*fp), both(*fm)
        out[f"dlnCKK_dln{name}"] = (np.log(kp) - np.log(km)) / (2 * h)
        out[f"dlnD3000_dln{name}"] = float((np.log(dp) - np.log(dm)) / (2 * h))
    return out
