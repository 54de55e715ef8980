"""Simulation calibration of the default template: the AMBER scaling of C^KK.

The package's physical C^KK models (``docs/theory.md``, "Calibration of the default") do
not respond to the reionization history as reionization simulations do: the
Battaglia/SPT model (``pksz.model: spt``, "velocity dilution only") has
d ln C^KK/d ln Δz ≈ 0, the bubble model ≈ 1.0–1.2. The default model (``amber``) keeps the
package's L shape — the physical C^KK of the SPT model at the same history, with its P_η,
its distance and its non-Limber suppression — and rescales its amplitude so that C^KK at a
pivot multipole follows the scaling fitted to the AMBER simulations,

    C^KK(L; z_mid, Δz_90) = C^KK_spt(L; θ) · [C^KK_spt(L_p; θ_fid) / C^KK_spt(L_p; θ)]
                            · (Δz_90/Δz_90,fid)^α_Δz (z_mid/z_mid,fid)^α_z,

with Δz_90 = z_05 − z_95 (AMBER's duration convention; conversion from the package's
history by :mod:`~ksztri_infer.theory.durations`). At the fiducial history the template
equals the SPT model's (so the shipped fiducial is unchanged); the exponents are presets
(:data:`SCALING_PRESETS`) with their sources.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SCALING_PRESETS", "DEFAULT_SCALING", "PowerLawScaling", "scaling_from_config"]

#: C^KK ∝ (Δz/Δz_pivot)^alpha_dz (z_mid/z_mid_pivot)^alpha_zmid; pivots are where the fit
#: was quoted (they do not change the log-derivatives)
SCALING_PRESETS = {
    "amber_spt24": {
        "alpha_dz": 1.737,
        "alpha_zmid": 2.519,
        "dz_pivot": 4.0,
        "zmid_pivot": 8.0,
        "dz_convention": "05-95",
        "source": ("power law fitted to the AMBER reionization simulations (Trac et al. "
                   "2022; Chen et al. 2023) by Raghunathan et al. (2024, SPT kSZ "
                   "trispectrum): C^KK ∝ (Δz_90/4)^1.737 (z_mid/8)^2.519, "
                   "Δz_90 = z_05 − z_95"),
    },
}
DEFAULT_SCALING = "amber_spt24"


@dataclass(frozen=True)
class PowerLawScaling:
    """The amplitude scaling of :mod:`this module <ksztri_infer.theory.calibration>`."""

    alpha_dz: float
    alpha_zmid: float
    dz_convention: str = "05-95"
    name: str = "custom"
    source: str = ""

    def factor(self, history, ref) -> float:
        """(Δz/Δz_ref)^α_Δz (z_mid/z_mid,ref)^α_z for two histories (``TanhHistory``)."""
        d = history.duration(self.dz_convention) / ref.duration(self.dz_convention)
        return float(d**self.alpha_dz * (history.z_mid / ref.z_mid) ** self.alpha_zmid)

    def describe(self) -> dict:
        return {"name": self.name, "alpha_dz": self.alpha_dz, "alpha_zmid": self.alpha_zmid,
                "dz_convention": self.dz_convention, "source": self.source}


def scaling_from_config(p) -> PowerLawScaling:
    """The scaling for a validated ``pksz`` config section (the config object's
    ``pksz``: preset + optional exponent overrides; ``docs/theory.md``)."""
    name = p.scaling
    if name not in SCALING_PRESETS:
        raise ValueError(f"pksz.scaling must be one of {sorted(SCALING_PRESETS)}, got {name!r}")
    pre = SCALING_PRESETS[name]
    a_dz = pre["alpha_dz"] if p.alpha_dz is None else float(p.alpha_dz)
    a_z = pre["alpha_zmid"] if p.alpha_zmid is None else float(p.alpha_zmid)
    custom = p.alpha_dz is not None or p.alpha_zmid is not None
    return PowerLawScaling(a_dz, a_z, pre["dz_convention"],
                           name=name + (" (exponents overridden)" if custom else ""),
                           source=pre["source"])
