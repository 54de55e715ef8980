"""Reionization-duration conventions: one place that converts between them.

A duration "p-q" is z_p − z_q, with z_p the redshift where the ionized fraction x_e = p %
(z_p > z_q for p < q). The conventions in use (``docs/theory.md``, "Durations"):

==========  ============================================  ================================
name        definition                                    used by
==========  ============================================  ================================
``05-95``   Δz_90 = z_05 − z_95 (90 % of reionization)    AMBER (Trac et al. 2022; Chen et
                                                          al. 2023) and SPT (Raghunathan
                                                          et al. 2024)
``10-90``   z_10 − z_90                                   the ACT DR6 paper's appendix;
                                                          :class:`TanhHistory` ``dz``
``25-75``   Δz_50 = z_25 − z_75                           Battaglia et al. (2013); SPT's
                                                          Δz_re,50
==========  ============================================  ================================

For the package's histories (:class:`~ksztri_infer.theory.reionization.TanhHistory`, a tanh
in a log-stretched redshift) every z_p − z_mid is proportional to the 10–90 duration at
fixed asymmetry, so the conversion between two conventions is a single ratio
(:func:`duration_ratio`); for the symmetric tanh it is closed form:
(z_p − z_q)/(z_10 − z_90) = [atanh(1 − 2p) − atanh(1 − 2q)] / [2 atanh(0.8)], giving
z_05 − z_95 = 1.3401 (z_10 − z_90) and z_25 − z_75 = ½ (z_10 − z_90) exactly.

Simulations are not tanh histories: AMBER's histories give Δz_50 = 0.387 Δz_90 + 0.009
(the relation SPT uses, :func:`amber_dz50_from_dz90`), where the tanh gives 0.373 Δz_90.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "DURATION_CONVENTIONS",
    "DEFAULT_DZ_CONVENTION",
    "LEGACY_DZ_CONVENTION",
    "AMBER_DZ50_RELATION",
    "check_dz_convention",
    "parse_dz_convention",
    "duration_ratio",
    "convert_duration",
    "amber_dz50_from_dz90",
    "amber_dz90_from_dz50",
]

#: the named conventions (any "p-q" with 0 < p < q < 100 is also accepted by the functions)
DURATION_CONVENTIONS = ("05-95", "10-90", "25-75")
#: the package's one default duration convention: the shipped grids' ``dz`` axis, the
#: template config's durations and a likelihood's ``dz`` when no grid says otherwise (AMBER's
#: Δz_90, the convention of the AMBER power law; ``docs/inference.md``, "Templates")
DEFAULT_DZ_CONVENTION = "05-95"
#: convention assumed for grid files written before grids recorded one
LEGACY_DZ_CONVENTION = "10-90"

#: Δz_50 = slope · Δz_90 + offset, fitted to AMBER histories (as used by Raghunathan et al.
#: 2024, SPT); durations in "25-75" and "05-95"
AMBER_DZ50_RELATION = {"slope": 0.387, "offset": 0.009,
                       "source": "Raghunathan et al. (2024, SPT-3G kSZ trispectrum), AMBER-calibrated"}

_C10 = float(np.arctanh(0.8))


def parse_dz_convention(name) -> tuple[float, float]:
    """('p-q') → (p, q) as fractions, validated; the names may be '5-95' or '05-95'."""
    try:
        lo, hi = (float(x) / 100.0 for x in str(name).split("-"))
    except ValueError as exc:
        raise ValueError(f"duration convention must look like '05-95', got {name!r}") from exc
    if not 0 < lo < hi < 1:
        raise ValueError(f"duration convention must be 'p-q' with 0 < p < q < 100, got {name!r}")
    return lo, hi


def check_dz_convention(name) -> str:
    """Return the canonical spelling ('05-95', not '5-95') of a duration convention."""
    lo, hi = parse_dz_convention(name)
    return f"{round(lo * 100):02d}-{round(hi * 100):02d}" if (
        abs(lo * 100 - round(lo * 100)) < 1e-9 and abs(hi * 100 - round(hi * 100)) < 1e-9
    ) else str(name)


def _unit_duration(name, a_z: float) -> float:
    """(z_p − z_q) for a history with z_10 − z_90 = 1 and asymmetry a_z (10–90 definition)."""
    lo, hi = parse_dz_convention(name)
    c_lo, c_hi = np.arctanh(1 - 2 * lo), np.arctanh(1 - 2 * hi)
    A = float(a_z)
    if not (np.isfinite(A) and A > 0):
        raise ValueError(f"a_z must be > 0, got {a_z!r}")
    if abs(A - 1.0) < 1e-9:
        return float((c_lo - c_hi) / (2 * _C10))
    # TanhHistory with dz = 1: a = A − 1/A, a·w = ln A / c_10, z_p − z_mid = expm1(a w c_p)/a
    a = A - 1.0 / A
    aw = np.log(A) / _C10
    return float((np.expm1(aw * c_lo) - np.expm1(aw * c_hi)) / a)


def duration_ratio(to, frm="10-90", a_z: float = 1.0) -> float:
    """(duration in ``to``) / (duration in ``frm``) for a package history of asymmetry a_z.

    ``a_z`` is the history's (z_10 − z_mid)/(z_mid − z_90); exact (closed form)."""
    return _unit_duration(to, a_z) / _unit_duration(frm, a_z)


def convert_duration(dz, frm: str, to: str, a_z: float = 1.0):
    """Convert duration(s) ``dz`` from convention ``frm`` to ``to`` (tanh-family histories).

    Vectorised over ``dz``; e.g. ``convert_duration(2.1, "10-90", "05-95")`` = 2.814.
    """
    return np.asarray(dz, dtype=float) * duration_ratio(to, frm, a_z) if np.ndim(dz) else \
        float(dz) * duration_ratio(to, frm, a_z)


def amber_dz50_from_dz90(dz90):
    """Δz_50 = z_25 − z_75 from Δz_90 = z_05 − z_95 by the AMBER-calibrated relation."""
    r = AMBER_DZ50_RELATION
    return r["slope"] * np.asarray(dz90, dtype=float) + r["offset"]


def amber_dz90_from_dz50(dz50):
    """Inverse of :func:`amber_dz50_from_dz90`."""
    r = AMBER_DZ50_RELATION
    return (np.asarray(dz50, dtype=float) - r["offset"]) / r["slope"]
