"""The demo's sizes and fixed choices (``docs/demo.md``, "Sizes").

A preset is a dict with the keys ``sky`` (overrides of the simulator config,
``docs/simulator.md``), ``measure`` (overrides of the measurement config,
``docs/measurement.md``) and ``sample`` (``walkers``, ``max_steps`` and the optional
``limit_atol`` of the sampler; ``docs/inference.md``, "Precision of limits"); optionally
``measurements``, the names of :data:`ksztri_infer.demo.steps.MEASUREMENTS` to run
(default: all; ``baseline`` is always among them).
"""

from __future__ import annotations

__all__ = ["DEFAULT", "FAST", "CURVED", "CURVED_FAST", "preset_for", "FG_PRIOR_SIGMA", "TAU_RMS"]

#: rms of the patchy-kSZ modulation τ of an injected sky (``docs/demo.md``, "Injection")
TAU_RMS = 0.3
#: width of the Gaussian prior A_fg ~ N(1, σ²) on the foreground template's amplitude
FG_PRIOR_SIGMA = 0.5

#: the default demo: the built-in 20°×20° sky at 0.5′ and the paper's simulation counts
DEFAULT = {
    "sky": {},
    "measure": {},
    # max_steps: room for the limits' 0.5% precision target; the nuisance amplitude A_fg's
    # limits (its lower 95% limit lies near zero) to ± 0.02 (4% of its prior σ)
    "sample": {"walkers": 24, "max_steps": 100000, "limit_atol": {"A_fg": 0.02}},
}
#: --fast: a 10°×10° patch at 0.75′ and fewer simulations
FAST = {
    "sky": {"geometry": {"shape": [800, 800], "res_arcmin": 0.75}, "lmax": 12000},
    "measure": {"sims": {"n_rdn0": 16, "n_cov": 40, "n_transfer": 4, "n_n1": 4}},
    "sample": {"walkers": 16, "max_steps": 100000, "limit_atol": {"A_fg": 0.02}},
}

#: ``--curved``: a 21°×20° equatorial CAR footprint (418 deg²) at 1.5′, the paper's ℓ range
#: 3000–4000 and its L bins; 48 covariance simulations for the 8 bins (Hartlap factor
#: (48 − 8 − 2)/47 = 0.81); the baseline measurement only (the whole demo: 23 min on 2 cores;
#: a lensing-hardened measurement took more than 18 min on top in a trial, so it is left
#: out). The Fourier-mode mask is off: on CAR it is a map operation whose transfer function
#: is not built (``docs/sphere.md``, "Measurement on the sphere").
CURVED = {
    "sky": {"geometry": {"kind": "car", "res_arcmin": 1.5, "dec_range_deg": [-10.5, 10.5],
                         "ra_range_deg": [0, 20]}, "lmax": 6000},
    "measure": {"fourier_mask": {"enabled": False},
                "sims": {"n_rdn0": 16, "n_cov": 48, "n_transfer": 4, "n_n1": 4}},
    "measurements": ["baseline"],
    "sample": {"walkers": 24, "max_steps": 100000, "limit_atol": {"A_fg": 0.02}},
}
#: ``--curved --fast`` (the CI smoke test): a 6°×6° CAR footprint at 3′ (sky ℓmax 3000), a
#: reduced filter range ℓ 1500–2500 with band 300 (analysis band-limit 2950), 3 L bins,
#: the baseline measurement only, few simulations (Hartlap (12 − 3 − 2)/11 = 0.64) and
#: chains of ≤ 8000 steps
CURVED_FAST = {
    "sky": {"geometry": {"kind": "car", "res_arcmin": 3.0, "dec_range_deg": [-3, 3], "ra_range_deg": [0, 6]},
            "lmax": 3000},
    "measure": {"lmin": 1500, "lmax": 2500, "band": 300.0, "L_edges": [60.0, 140.0, 220.0, 300.0],
                "fourier_mask": {"enabled": False},
                "sims": {"n_rdn0": 4, "n_cov": 12, "n_transfer": 2, "n_n1": 0}},
    "measurements": ["baseline"],
    "sample": {"walkers": 16, "max_steps": 8000, "limit_atol": {"A_fg": 0.02}},
}


def preset_for(fast: bool, curved: bool) -> dict:
    """The preset of ``ksztri demo [--fast] [--curved]``."""
    if curved:
        return CURVED_FAST if fast else CURVED
    return FAST if fast else DEFAULT
