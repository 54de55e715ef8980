"""Names of the C^KK normalisation conventions, shared by the estimator and the theory.

A measurement and a template can only be compared in the same convention, so both sides
take their names from here and :func:`require_same` refuses a mismatch. The conventions
(``docs/conventions.md``, "Normalisation conventions"):

``unit``
    The package's own: K has unit response to a modulation field with coupling
    f^K = u_l u_{L−l}, K = N_L ∫ W W T T.
``filter``
    K divided by ∫ d²l/(2π)² W^A_l W^B_{L−l} (≈ ∫ l dl/2π W² at L → 0).
``r24_act``
    K divided by F̄ = ∫ W_l² B_l² F_l d ln l (the ACT DR6 appendix and its plotting code).
``r24_spt``
    K divided by F̄ = ∫ d²l/(2π)² W_l² B_l² F_l = ∫ l dl/2π W² B² F (SPT's own code);
    for B = F = 1 this is the L → 0 limit of ``filter``.

Conversions are per-L multiplicative factors c_L on K (c_L² on C^KK).
"""

from __future__ import annotations

__all__ = ["CONVENTIONS", "DEFAULT_CONVENTION", "LEGACY_NAMES", "check_convention", "require_same"]

CONVENTIONS = ("unit", "filter", "r24_act", "r24_spt")
DEFAULT_CONVENTION = "unit"

#: names used by files written before the names were unified (read-only compatibility)
LEGACY_NAMES = {"ksztri": "unit", "r24": "r24_act"}


def check_convention(name, *, legacy: bool = False) -> str:
    """Return ``name`` if it is a known convention, else raise ValueError naming it.

    ``legacy=True`` (for reading old files) maps :data:`LEGACY_NAMES` to their new names.
    """
    if legacy and name in LEGACY_NAMES:
        return LEGACY_NAMES[name]
    if name not in CONVENTIONS:
        hint = f" (renamed {LEGACY_NAMES[name]!r})" if name in LEGACY_NAMES else ""
        raise ValueError(f"unknown normalisation convention {name!r}{hint}; use one of {CONVENTIONS}")
    return name


def require_same(a, b, what_a: str = "measurement", what_b: str = "template") -> str:
    """Refuse to combine quantities in different conventions; returns the common name."""
    ca = check_convention(a, legacy=True)
    cb = check_convention(b, legacy=True)
    if ca != cb:
        raise ValueError(
            f"normalisation conventions differ: {what_a} is in {ca!r}, {what_b} in {cb!r}"
        )
    return ca
