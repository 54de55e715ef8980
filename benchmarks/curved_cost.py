"""Timing model of a curved-sky (CAR) measurement (``docs/sphere.md``, "Curved measurement cost").

Every simulation of ``ksztri measure`` on CAR is a fixed list of transforms:

* drawing, masking and analysing one simulation of m splits and n_v leg variants: per split
  and variant one alm2map and one map2alm on the *analysis* grid (band-limit ℓ_a = ℓ_max +
  L_max/2 + band), then one alm2map per leg factor (n_f; 1 for the plain K) on the
  estimator's *working* grid (N ≥ 2ℓ_max + L_max + 1 rows) — :func:`transforms_per_sim`;
* every K one map2alm at L_max on the working grid (``sphere.lowm`` where cheaper): an
  RDN0 index has 6 + 1 (mean field) + 12 + 1 (MCN0) + 12 + 1 (RDN0) = 33 K's at m = 4, a
  covariance simulation 6 + 1, a transfer injection 4 (and 3 + 5 analysis-grid transforms,
  4 leg maps).

Costs are in SHT units U (one alm2map at ℓ_max on the working grid's footprint). An SHT
costs ∝ n_rings × ℓ_max × m_max (the Legendre sums; ring FFTs are of the full ring, so the
RA extent hardly matters): U(Δδ, ℓ_max) = U₀ · (n_rings / n_rings,0) · (ℓ_max/ℓ_max,0)²
with n_rings = Δδ/180° · N. :func:`survey_seconds` gives a full measurement on N MPI
ranks (each rank one contiguous block of indices, its first simulation drawn cold).
"""

from __future__ import annotations

import math

__all__ = ["transforms_per_sim", "CALIBRATION", "unit_seconds", "survey_seconds", "survey_table"]

#: measured by ``ksztri bench --curved`` (benchmarks/curved_measure.py) on this machine, one
#: SHT thread, ℓ_max 4000, L_max 300, band 500, a 20° × 20° equatorial footprint (960 working
#: rings): the unit in CPU seconds and each kind of transform in units (docs/sphere.md)
CALIBRATION = {
    "lmax0": 4000, "dec_extent0_deg": 20.0, "unit0_seconds": 1.25,
    "analysis_alm2map": 0.75, "analysis_map2alm": 0.53, "leg_alm2map": 0.98, "k_map2alm": 0.03,
    "overhead_per_sim": 2.4,
}


def transforms_per_sim(kind: str, splits: int = 4, variants: int = 1, leg_factors: int = 1) -> dict:
    """The transforms of one simulation of ``kind`` ("rdn0" index, "cov", "transfer"):
    ``{"analysis_alm2map", "analysis_map2alm", "leg_alm2map", "k_map2alm": counts}``."""
    m, nv = int(splits), int(variants)
    draw = {"analysis_alm2map": m * nv, "analysis_map2alm": m * nv, "leg_alm2map": m * nv * leg_factors}
    pairs = m * (m - 1)
    if kind == "rdn0":  # K(s,s) symmetric + coadd, K(s,s') and K(d,s) all ordered pairs + coadd
        return {**draw, "k_map2alm": pairs // 2 + 1 + 2 * (pairs + 1)}
    if kind == "cov":
        return {**draw, "k_map2alm": pairs // 2 + 1}
    if kind == "transfer":  # τ, g₁, g₂ maps; x, x₀ per g and m²τ analysed; coadd K's of x, x₀
        return {"analysis_alm2map": 3, "analysis_map2alm": 5, "leg_alm2map": 4 * leg_factors,
                "k_map2alm": 4}
    raise ValueError(f"kind must be 'rdn0', 'cov' or 'transfer', got {kind!r}")


def sim_units(kind: str, cal: dict = CALIBRATION, **counts) -> float:
    """SHT units of one simulation of ``kind`` (:func:`transforms_per_sim` × ``cal``)."""
    n = transforms_per_sim(kind, **counts)
    return sum(n[k] * cal[k] for k in n) + cal["overhead_per_sim"]


def _rings(dec_extent_deg: float, lmax: float, Lmax: float) -> float:
    from ksztri_infer.sphere.geometry import friendly_rows

    return dec_extent_deg / 180.0 * friendly_rows(2 * math.ceil(lmax) + math.ceil(Lmax) + 1)


def unit_seconds(dec_extent_deg: float, lmax: float = 4000.0, Lmax: float = 300.0, threads: int = 1,
                 thread_efficiency: float = 0.8, cal: dict = CALIBRATION) -> float:
    """U(Δδ, ℓ_max) of the module doc (seconds; ``threads`` SHT threads at that efficiency)."""
    r = _rings(dec_extent_deg, lmax, Lmax) / _rings(cal["dec_extent0_deg"], cal["lmax0"], Lmax)
    speed = 1.0 if threads <= 1 else threads * thread_efficiency
    return cal["unit0_seconds"] * r * (lmax / cal["lmax0"]) ** 2 / speed


def survey_seconds(dec_extent_deg: float, ranks: int = 1, n_rdn0: int = 64, n_cov: int = 128,
                   n_transfer: int = 16, lmax: float = 4000.0, Lmax: float = 300.0, threads: int = 1,
                   setup_units: float = 100.0, cal: dict = CALIBRATION) -> dict:
    """Seconds of a full measurement on ``ranks`` MPI ranks (module doc): per loop the
    largest rank's block (⌈n/N⌉ simulations; the RDN0 block one cold draw more), plus
    ``setup_units`` (reading and band-limiting 0.5′ maps, ≈ 15 units a split on an ACT-wide
    band; the calibration draws; the data's legs: ≈ 100 units)."""
    u = unit_seconds(dec_extent_deg, lmax, Lmax, threads, cal=cal)
    n = int(ranks)
    draw = sim_units("cov", cal) - transforms_per_sim("cov")["k_map2alm"] * cal["k_map2alm"]
    loops = {
        "rdn0": math.ceil(n_rdn0 / n) * sim_units("rdn0", cal) + draw,
        "covariance": math.ceil(n_cov / n) * sim_units("cov", cal),
        "transfer": math.ceil(n_transfer / n) * sim_units("transfer", cal),
    }
    out = {k: v * u for k, v in loops.items()}
    out["setup"] = setup_units * u
    out["total"] = sum(out.values())
    out["unit_seconds"] = u
    return out


def survey_table(dec_extents=(20.0, 40.0, 86.0), ranks=(1, 4, 16, 64), threads: int = 1) -> list:
    """Rows (Δδ, N ranks, total hours) of :func:`survey_seconds` at its defaults."""
    return [(d, n, survey_seconds(d, n, threads=threads)["total"] / 3600.0)
            for d in dec_extents for n in ranks]
