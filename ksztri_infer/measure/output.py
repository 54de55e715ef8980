"""Writing a measurement: ``measurement.json``, ``measurement_sims.npz`` and plots, atomically.

``measurement.json`` holds the keys of ``docs/measurement.md`` ("Output"); the NPZ holds
the per-simulation spectra. Plots: C_L^KK with errors (negative points as open
symbols), RDN0 against MCN0 (and the semi-analytic RDN0), the mean-field correction and
the bias budget per L bin.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..flatsky.io import atomic_path

__all__ = ["write_measurement", "plot_measurement"]


def write_measurement(out_dir, result: dict, plots: bool = True) -> list:
    """Write the products of :func:`~.pipeline.run_measurement` under ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with atomic_path(out_dir / "measurement_sims.npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **result["arrays"])
    written.append("measurement_sims.npz")
    if plots:
        written += plot_measurement(out_dir, result["measurement"])
    with atomic_path(out_dir / "measurement.json") as tmp:
        tmp.write_text(json.dumps(result["measurement"], indent=1))
    written.append("measurement.json")
    return written


def _arr(x):
    return np.array([np.nan if v is None else v for v in x], dtype=float)


def plot_measurement(out_dir, m: dict) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    L = _arr(m["L_centers"])
    c, e = _arr(m["clkk"]), _arr(m["clkk_err"])
    files = []

    fig, ax = plt.subplots(figsize=(6, 4))
    pos = c >= 0
    ax.errorbar(L[pos], c[pos], e[pos], fmt="o", color="C0", label="C_L^KK")
    ax.errorbar(L[~pos], -c[~pos], e[~pos], fmt="o", mfc="none", color="C0", label="−C_L^KK (negative)")
    ax.set_yscale("log")
    ax.set_xlabel("L")
    ax.set_ylabel(f"C_L^KK ({m['convention']})")
    ax.set_title(
        f"{m['estimator']} legs {'/'.join(m['legs'])}, {'cross-split' if m['cross_only'] else 'coadd'}"
    )
    ax.legend()
    files.append(_save(fig, out_dir, "clkk.png"))

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, lab in (("rdn0", "RDN0 (MC)"), ("rdn0_semi_analytic", "RDN0 (semi-analytic)"), ("mcn0", "MCN0")):
        ax.plot(L, _arr(m[key]), "o-", label=lab)
    ax.plot(L, _arr(m["clkk_raw"]), "k.", label="raw C[K̂,K̂]")
    ax.set_xlabel("L")
    ax.set_ylabel("power (masked maps)")
    ax.legend()
    files.append(_save(fig, out_dir, "rdn0_mcn0.png"))

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(L, _arr(m["meanfield_correction"]), "o-")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("L")
    ax.set_ylabel("mean-field correction to C[K̂,K̂]")
    files.append(_save(fig, out_dir, "meanfield.png"))

    fig, ax = plt.subplots(figsize=(6, 4))
    norm = m["w4"] * _arr(m["transfer"])
    terms = {"RDN0": _arr(m["rdn0"]) / norm, "mean field": _arr(m["meanfield_correction"]) / norm}
    if m.get("n1") is not None:
        terms["N1"] = _arr(m["n1"]) / norm
    for lab, v in terms.items():
        ax.plot(L, np.abs(v) / e, "o-", label=lab)
    ax.set_yscale("log")
    ax.set_xlabel("L")
    ax.set_ylabel("|bias term| / σ(C_L^KK)")
    ax.legend()
    files.append(_save(fig, out_dir, "bias_budget.png"))
    return files


def _save(fig, out_dir, name) -> str:
    import matplotlib.pyplot as plt

    with atomic_path(Path(out_dir) / name) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return name
