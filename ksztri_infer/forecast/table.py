"""What a forecast writes: its JSON form (forecast.json) and the Markdown table (forecast.md).

``docs/forecast.md`` ("Outputs"). :func:`~ksztri_infer.forecast.fisher.run_forecast`
refuses a non-finite σ, so the σ values are finite numbers (a non-finite one would still be
written as JSON null and shown as ∞ in the table); JSON is strict
(:func:`ksztri_infer.outputs.to_json_value`: no NaN or Infinity tokens).
"""

from __future__ import annotations

import numpy as np

from ..outputs import to_json_value

__all__ = ["forecast_json", "forecast_table"]


def _experiment_json(e) -> dict:
    return {"name": e.name, "channels": [c.name for c in e.instrument.channels],
            "f_sky": e.f_sky, "n_splits": e.n_splits, "lmin": e.lmin,
            "lmax": e.lmax, "ilc": e.ilc, "estimator": e.estimator,
            "hardening": e.hardening, "fourier_mask": e.fourier_mask,
            "config": e.config}


def forecast_json(fc) -> dict:
    """The plain-JSON form of a :class:`~ksztri_infer.forecast.fisher.Forecast`: the keys
    of ``docs/forecast.md``, "Outputs" (``params``, ``fiducial``, ``fisher``, ``cov``,
    ``sigma``, ``snr``) and the spectra behind them (C^KK dimensionless, unit convention)."""
    return to_json_value({
        "params": list(fc.params),
        "fiducial": {k: float(v) for k, v in fc.fiducial.items()},
        "fisher": np.asarray(fc.fisher),
        "cov": np.asarray(fc.cov),
        "sigma": {k: (None if not np.isfinite(v) else float(v)) for k, v in fc.sigma.items()},
        "snr": float(fc.snr),
        "summary": fc.summary,
        "experiment": _experiment_json(fc.experiment),
        "L_edges": np.asarray(fc.L_edges),
        "clkk": {k: np.asarray(v) for k, v in fc.clkk.items()},
        "n0": np.asarray(fc.n0),
        "covariance": np.asarray(fc.covariance),
        "derivatives": {k: np.asarray(v) for k, v in fc.derivatives.items()},
        "derivative_steps": fc.steps,
        "details": fc.details,
        "convention": "unit",
        "dz_convention": "05-95",
    })


def _cell(x, fmt="{:.3g}") -> str:
    if x is None:
        return "—"
    return "∞" if not np.isfinite(x) else fmt.format(x)


def forecast_table(forecasts) -> str:
    """Markdown table of σ(A_kSZ), σ(z_mid), σ(Δz) for a list of forecasts."""
    forecasts = list(forecasts)
    with_d = any("sigma_dz_kk_tau_d3000" in fc.summary for fc in forecasts)
    rows = ["| experiment | l_max | f_sky | splits | flux cut [mJy] | S/N(A_kSZ) | σ(A_kSZ) "
            "| σ(z_mid) C^KK | σ(Δz) C^KK | σ(z_mid) C^KK+τ | σ(Δz) C^KK+τ |"
            + (" σ(Δz) τ+D_3000 | σ(Δz) C^KK+τ+D_3000 |" if with_d else ""),
            "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if with_d else "")]
    f = _cell
    for fc in forecasts:
        e, s = fc.experiment, fc.summary
        rows.append(f"| {e.name} | {e.lmax} | {e.f_sky:g} | {e.n_splits} "
                    f"| {fc.details['flux_cut_mjy']:.2f} | {f(fc.snr, '{:.1f}')} "
                    f"| {f(s['sigma_A_kSZ'])} | {f(s['sigma_z_mid_kk_only'])} | {f(s['sigma_dz_kk_only'])} "
                    f"| {f(s['sigma_z_mid_kk_tau'])} | {f(s['sigma_dz_kk_tau'])} |"
                    + (f" {f(s.get('sigma_dz_tau_d3000_only'))} | {f(s.get('sigma_dz_kk_tau_d3000'))} |"
                       if with_d else ""))
    return "\n".join(rows) + "\n"
