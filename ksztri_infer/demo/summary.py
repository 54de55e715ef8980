"""The demo's summary: ``demo_summary.json`` and the printed lines (``docs/demo.md``,
"Reading the summary").

The baseline C_L^KK bins (unit convention) with their errors, the generalised-least-squares
amplitude of the kSZ template at the fiducial-like grid node (z_mid = 10, Δz_90 = 2.8;
Hartlap factor on the inverse covariance), the same with the foreground table
subtracted (their difference is the table's ΔA_kSZ), the MCMC's 95% upper limit on A_kSZ
and mean A_fg, the same amplitudes in units of the AMBER(8, 4) template of SPT 2024 (× the
GLS factor f of the fiducial template for this filter), and the steps' log (name,
ran/reused, seconds).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..inference.precision import fmt_limit
from .presets import FG_PRIOR_SIGMA

__all__ = ["amplitude_fit", "amber_factor", "demo_summary", "format_summary"]


def amplitude_fit(m: dict, grid_path: Path, subtract=None) -> dict:
    """GLS amplitude of the measurement (less ``subtract``, e.g. the foreground template)
    against the grid's fiducial-like node (Hartlap)."""
    from ..theory.templates import TemplateGrid

    g = TemplateGrid.from_npz(grid_path)
    t = np.asarray(g.eval(10.0, 2.8), float)  # ≈ the fiducial history (Δz_90 = 1.34 × 2.1)
    c = np.asarray(m["clkk"], float)
    if subtract is not None:
        c = c - np.asarray(subtract, float)
    cov = np.asarray(m["cov"], float)
    n, nb = m["n_sims"], c.size
    icov = np.linalg.inv(cov) * (n - nb - 2) / (n - 1)
    f = float(t @ icov @ t)
    return {"value": float(t @ icov @ c) / f, "sigma": f**-0.5, "template": "grid at z_mid=10, dz_90=2.8",
            "amber_factor": amber_factor(m, t)}


def amber_factor(m: dict, t) -> float:
    """f with A_AMBER = f × A for the template ``t`` on measurement ``m``'s bins and filter
    (GLS projection on the AMBER(8, 4) template with ``m``'s covariance,
    :func:`~ksztri_infer.theory.amber.amber_units_factor`)."""
    from ..theory.amber import amber_units_factor

    cfg = m["config"]
    return amber_units_factor(t, m["L_edges"], cfg["lmin"], cfg["lmax"], cov=np.asarray(m["cov"], float))


def demo_summary(run, m: dict, grid: Path, fg: tuple, flags: dict) -> dict:
    """The summary dict of ``run`` (a :class:`~ksztri_infer.demo.steps.DemoRun`):
    ``m`` the baseline measurement, ``grid`` the kSZ grid, ``fg`` (parsed
    ``foreground.json``, template path), ``flags`` {fast, injection, pksz_power_boost}."""
    from ..inference.templates import read_table

    out = run.out
    fg_info, fg_npz = fg
    summary = json.loads((out / "chains_amplitude" / "summary.json").read_text())
    amp = summary["params"]["A_kSZ"]
    fg_base = read_table(fg_info["tables"]["baseline"], column="clkk")[1]
    fit = amplitude_fit(m, grid)
    fit_fg = amplitude_fit(m, grid, subtract=fg_base)
    curved = {"curved": True, "sizes": flags["sizes"]} if flags.get("curved") else {}
    return {
        "out": str(out),
        "fast": flags["fast"],
        **curved,
        "injection": flags["injection"],
        "pksz_power_boost": flags["pksz_power_boost"],
        "L_centers": m["L_centers"],
        "clkk": m["clkk"],
        "clkk_err": m["clkk_err"],
        "amplitude_fit": fit,
        "amplitude_fit_fg_subtracted": fit_fg,
        "foreground": {"template": str(fg_npz), "table": fg_info["tables"]["baseline"],
                       # the GLS amplitude of the table itself: A_kSZ(GLS) less that with
                       # the template subtracted
                       "delta_A_kSZ": fit["value"] - fit_fg["value"], "prior_A_fg": [1.0, FG_PRIOR_SIGMA],
                       "realisation": fg_info["realisation"]},
        "A_fg_mean": summary["params"].get("A_fg", {}).get("mean"),
        "A_kSZ_upper_95": amp.get("upper_95"),
        "A_kSZ_upper_95_mc_error": amp.get("upper_95_mc_error"),
        "amber_units": _amber_summary(fit, fit_fg, amp, m),
        "A_kSZ_mean": amp.get("mean"),
        "converged": summary.get("converged"),
        "report": str(out / "report.md"),
        "steps": run.log,
        "elapsed_s": round(time.time() - run.t_start, 1),
    }


def _amber_summary(fit: dict, fit_fg: dict, amp: dict, m: dict) -> dict:
    """The summary's numbers again in AMBER(8, 4) units (× the GLS factor f of the fiducial
    template for this filter: ``docs/demo.md``)."""
    f = fit["amber_factor"]
    up = amp.get("upper_95")
    return {"factor": f, "filter_ell": [m["config"]["lmin"], m["config"]["lmax"]],
            "amplitude_fit": {"value": f * fit["value"], "sigma": abs(f) * fit["sigma"]},
            "amplitude_fit_fg_subtracted": {"value": f * fit_fg["value"], "sigma": abs(f) * fit_fg["sigma"]},
            "A_upper_95": None if up is None else f * up,
            "A_upper_95_mc_error": None if amp.get("upper_95_mc_error") is None
            else abs(f) * amp["upper_95_mc_error"],
            "reference": "AMBER(8, 4) template of Raghunathan et al. 2024 (docs/theory.md §11)"}


def _curved_sizes(sizes: dict) -> str:
    """The curved demo's footprint, filter range and simulation counts, in one line."""
    from ..filter_schema import DEFAULT_L_EDGES

    g, m = sizes["sky"]["geometry"], sizes["measure"]
    (d0, d1), (a0, a1) = g["dec_range_deg"], g["ra_range_deg"]
    dsin = np.sin(np.radians(d1)) - np.sin(np.radians(d0))
    area = np.degrees(np.degrees(np.radians((a1 - a0) % 360) * dsin))  # deg²
    s = m["sims"]
    nb = len(m.get("L_edges", DEFAULT_L_EDGES)) - 1
    return (f"CAR footprint dec {d0:g}..{d1:g}°, RA {a0:g}..{a1:g}° ({area:.0f} deg²) "
            f"at {g['res_arcmin']:g}′; "
            f"filter ℓ {m.get('lmin', 3000)}–{m.get('lmax', 4000)}, {nb} L bins; simulations: "
            f"{s['n_rdn0']} RDN0, {s['n_cov']} covariance, {s['n_transfer']} transfer, {s['n_n1']} N1")


def _limit(value: float, mc_error) -> str:
    """A 95% limit with its Monte-Carlo error (``inference.precision.fmt_limit``); one decimal
    without one (summaries of chains run before the errors existed)."""
    return f"{value:.1f}" if mc_error is None else fmt_limit(value, mc_error)


def format_summary(res: dict) -> str:
    """The lines ``ksztri demo`` prints for the summary dict ``res``."""
    kind = ("curved, " if res.get("curved") else "") + ("fast" if res["fast"] else "default")
    lines = [f"ksztri demo ({kind}) -> {res['out']}  [{res['elapsed_s']:.0f} s]"]
    if res.get("curved"):
        lines.append(_curved_sizes(res["sizes"]))
    lines.append("  L      C_L^KK        σ")
    for L, c, e in zip(res["L_centers"], res["clkk"], res["clkk_err"]):
        lines.append(f"  {L:6.1f} {c: .3e}  {e:.3e}")
    f = res["amplitude_fit"]
    lines.append(
        f"A_kSZ (GLS, fiducial shape) = {f['value']:.1f} ± {f['sigma']:.1f}"
        + (f"   (injected {res['injection']:g})" if res["injection"] else "   (no injection)")
    )
    fg = res.get("foreground")
    ff = res.get("amplitude_fit_fg_subtracted")
    if fg and ff:
        lines.append(
            f"foregrounds: template ΔC^KK of this sky's residual foregrounds (ΔA_kSZ = "
            f"{fg['delta_A_kSZ']:.1f}); A_kSZ (GLS, template subtracted) = "
            f"{ff['value']:.1f} ± {ff['sigma']:.1f}"
        )
    if res["A_kSZ_upper_95"] is not None:
        fgtxt = (f"A_fg ~ N(1, {fg['prior_A_fg'][1]:g}²) marginalised; " if fg else "")
        lines.append(
            f"A_kSZ < {_limit(res['A_kSZ_upper_95'], res.get('A_kSZ_upper_95_mc_error'))} at 95% "
            f"(MCMC, fiducial history; {fgtxt}"
            f"converged: {res['converged']})"
        )
    au = res.get("amber_units")
    if au:
        a, af = au["amplitude_fit"], au["amplitude_fit_fg_subtracted"]
        lim = ("" if au["A_upper_95"] is None else
               f"; 95% limit < {_limit(au['A_upper_95'], au.get('A_upper_95_mc_error'))}")
        lines.append(
            f"in AMBER(8, 4) units (× f = {au['factor']:.3f}, filter ℓ {au['filter_ell'][0]}–"
            f"{au['filter_ell'][1]}): A_AMBER (GLS) = {a['value']:.1f} ± {a['sigma']:.1f}, template "
            f"subtracted {af['value']:.1f} ± {af['sigma']:.1f}{lim}"
        )
    if res["pksz_power_boost"]:
        lines.append(
            f"note: the injection raises the sky's patchy-kSZ power {res['pksz_power_boost']:.0f}× "
            "over the filter's (τ kept small), so that it is detectable on this patch"
        )
    lines.append(f"report: {res['report']}")
    return "\n".join(lines)
