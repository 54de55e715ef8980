"""``ksztri demo``: the whole analysis on the built-in simulated sky (``docs/demo.md``).

simulate (ACT-DR6-like, 4 splits, five channels, lensing, foregrounds, optionally an
injected patchy-kSZ signal) → sources → ILC → measurement (baseline and
lensing-hardened) → templates for that filter and those bins (the kSZ grid, and the
foreground-bias templates ΔC_L^KK of the sky's residual foregrounds) → sampling (kSZ
template plus the foreground template with a nuisance amplitude) → report. Every step
writes its own folder under OUT and is skipped when that folder (its last output)
exists, so a rerun resumes; each step is the package's own command, so the demo
exercises what a user runs.

The pieces: :mod:`.presets` (sizes and fixed choices), :mod:`.injection` (the injected
patchy-kSZ sky), :mod:`.steps` (the steps runner and the analysis steps),
:mod:`.foreground` (the foreground-bias step), :mod:`.summary` (``demo_summary.json``
and the printed lines).
"""

from __future__ import annotations

from pathlib import Path

from ..outputs import write_json
from .foreground import foreground_templates, overlay_foregrounds
from .presets import DEFAULT, FAST, FG_PRIOR_SIGMA, TAU_RMS, preset_for
from .steps import DemoRun, ksz_templates, measure, preprocess, sample_and_report, simulate_sky
from .summary import demo_summary, format_summary

__all__ = ["run_demo", "format_summary", "FAST", "DEFAULT", "FG_PRIOR_SIGMA", "TAU_RMS"]


def run_demo(out_dir, fast: bool = False, injection: float = 0.0, seed: int = 0, quiet: bool = False,
             preset: dict | None = None, curved: bool = False) -> dict:
    """Run the demo (module doc) into ``out_dir``; returns the summary it prints (also
    written to ``demo_summary.json``). ``injection``: injected C^KK in units of the
    fiducial template (0: none). ``curved``: the CAR sky of :data:`~.presets.CURVED`
    (``_FAST``). ``preset``: another size (a dict with the same keys; the tests' tiny one)."""
    if preset is None:
        preset = preset_for(fast, curved)
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    run = DemoRun(out, seed=seed, quiet=quiet)
    boost = simulate_sky(run, preset, injection)
    preprocess(run, preset)
    results = measure(run, preset)
    grid = ksz_templates(run, results["baseline"])
    fg = foreground_templates(run, results)
    overlay_foregrounds(out, results, fg[0])
    sample_and_report(run, preset, grid, fg[0]["tables"]["baseline"])
    flags = {"fast": fast, "curved": curved, "injection": injection, "pksz_power_boost": boost,
             "sizes": {"sky": preset["sky"], "measure": preset["measure"]}}
    res = demo_summary(run, results["baseline"], grid, fg, flags)
    write_json(out / "demo_summary.json", res)
    return res
