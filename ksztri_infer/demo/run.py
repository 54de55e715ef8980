"""``ksztri demo``: the whole analysis on the built-in simulated sky (``docs/demo.md``).

simulate (ACT-DR6-like, 4 splits, five channels, lensing, foregrounds, optionally an
injected patchy-kSZ signal) → sources → ILC → measurement (baseline and
lensing-hardened) → templates for that filter and those bins (the kSZ grid, and the
foreground-bias templates ΔC_L^KK of the sky's residual foregrounds) → sampling (kSZ
template plus the foreground template with a nuisance amplitude) → report. Every step
writes its own folder under OUT and is skipped when that folder (its last output)
exists, so a rerun resumes; each step is the package's own command, so the demo
exercises what a user runs.

The foreground templates: ``ksztri templates foreground`` with ``data`` set to the
demo's own ``sky/``, ``sources/`` and ``ilc/`` (docs/foregrounds.md): the foregrounds of
*this* sky, redrawn from its seed, minus the models the ``sources`` step subtracted,
through the ``ilc`` step's weights, with each measurement's estimator (legs, hardening)
and filter (C^tot, ℓ range, L bins, Fourier mask; the estimator fingerprints are checked
against the measurements'); mean field and N0 removed as for any template. One
realisation, the data's own: a known approximation (the template also removes this
sky's foreground scatter, so the foreground term is known better than it would be for
real data), chosen because a new sky costs the whole source finding (minutes on the
default patch). The likelihoods get a component ``foregrounds`` = A_fg × ΔC_L^KK(total)
/ T_L (the measurement's transfer, by which its C^KK was divided) with A_fg ~ N(1,
``FG_PRIOR_SIGMA``²), marginalised in the chains; the summary gives the template's
ΔA_kSZ and the GLS amplitude with the template subtracted.

The injection: ``--injection A`` makes the sky's patchy kSZ a field g·sqrt(1+τ) whose
C_L^KK in the measurement's normalisation is A times the fiducial template. τ is kept
small (rms ≈ ``TAU_RMS``) and the patchy-kSZ power is raised instead: K̂ responds as
(C^pkSZ_sky / C^pkSZ_filter) τ, so C^KK = b² C^ττ with b the power ratio. A detectable
injection on a 400 deg² patch needs b of several tens (the physical signal is far below
the noise of one such patch, as it is for ACT DR6): the demo says so in its summary.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import yaml

__all__ = ["run_demo", "FAST", "DEFAULT", "FG_PRIOR_SIGMA"]

TAU_RMS = 0.3
#: width of the Gaussian prior A_fg ~ N(1, σ²) on the foreground template's amplitude
FG_PRIOR_SIGMA = 0.5

#: the default demo: the built-in 20°×20° sky at 0.5′ and the paper's simulation counts
DEFAULT = {
    "sky": {},
    "measure": {},
    "sample": {"walkers": 24, "max_steps": 6000},
}
#: --fast: a 10°×10° patch at 0.75′ and fewer simulations
FAST = {
    "sky": {"geometry": {"shape": [800, 800], "res_arcmin": 0.75}, "lmax": 12000},
    "measure": {"sims": {"n_rdn0": 16, "n_cov": 40, "n_transfer": 4, "n_n1": 4}},
    "sample": {"walkers": 16, "max_steps": 6000},
}


def _cli(argv: list) -> None:
    from ..cli import main

    rc = main([str(a) for a in argv])
    if rc != 0:
        raise ValueError(f"ksztri {' '.join(map(str, argv))} failed (exit {rc})")


def _step(name: str, path: Path, fn, log: list) -> None:
    t0 = time.time()
    if path.exists():
        log.append((name, "reused", 0.0))
        return
    fn()
    log.append((name, "ran", round(time.time() - t0, 1)))


def _injection_files(out: Path, amplitude: float, lmax: int) -> tuple[dict, float]:
    """Sky config overrides for an injected C^KK = amplitude × fiducial (module doc)."""
    from ..measure.pipeline import fiducial_clkk
    from ..theory.filters import filter_pksz

    out.mkdir(parents=True, exist_ok=True)
    ell = np.arange(lmax + 1, dtype=float)
    u2 = filter_pksz("fiducial", lmax)
    shape = fiducial_clkk(lmax + 1, l_top=1500)
    # rms τ for C^ττ = shape on a 1-sr-normalised sky: Σ_L (2L+1)/(4π) C_L
    var = float(np.sum((2 * ell + 1) / (4 * np.pi) * shape))
    kappa = TAU_RMS**2 / var
    b = np.sqrt(amplitude / kappa)
    np.savez(out / "pksz_cl.npz", cl=b * u2)
    np.savez(out / "tautau_cl.npz", cl=kappa * shape)
    d3000 = float(b * u2[3000] * 3000 * 3001 / (2 * np.pi))
    return {
        "components": {
            "patchy_ksz": {
                "enabled": True,
                "d3000": d3000,
                "cl_file": str(out / "pksz_cl.npz"),
                "tautau": {"cl_file": str(out / "tautau_cl.npz")},
            }
        }
    }, b


def run_demo(out_dir, fast: bool = False, injection: float = 0.0, seed: int = 0, quiet: bool = False,
             preset: dict | None = None) -> dict:
    """Run the demo (module doc); returns the summary it prints. ``preset``: another size
    than :data:`FAST` / :data:`DEFAULT` (a dict with the same keys; the tests' tiny one)."""
    from ..config import merge

    if preset is None:
        preset = FAST if fast else DEFAULT
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    log = []
    t_start = time.time()
    q = ["--quiet"] if quiet else []

    # 1. the sky
    sky_cfg = merge({"seed": seed}, preset["sky"])
    boost = None
    if injection > 0:
        over, boost = _injection_files(out / "injection", injection, 20000)
        sky_cfg = merge(sky_cfg, over)
    (out / "configs").mkdir(exist_ok=True)
    sky_yaml = out / "configs" / "sky.yaml"
    sky_yaml.write_text(yaml.safe_dump(sky_cfg))
    _step(
        "simulate",
        out / "sky",
        lambda: _cli(["simulate", "--config", sky_yaml, "--out", out / "sky", "--seed", seed, *q]),
        log,
    )
    _step(
        "sources",
        out / "sources",
        lambda: _cli(["sources", "--maps", out / "sky", "--out", out / "sources"]),
        log,
    )
    _step("ilc", out / "ilc", lambda: _cli(["ilc", "--maps", out / "sources", "--out", out / "ilc", *q]), log)

    # 2. measurements
    results = {}
    for name, extra in (("baseline", {}), ("lensing_hardened", {"hardening": "lensing"})):
        cfg = merge({"executor": {"kind": "processes", "processes": 2}}, merge(preset["measure"], extra))
        path = out / "configs" / f"measure_{name}.yaml"
        path.write_text(yaml.safe_dump(cfg))
        mdir = out / f"measure_{name}"
        _step(
            f"measure ({name})",
            mdir / "measurement.json",
            lambda mdir=mdir, path=path: _cli(
                [
                    "measure",
                    "--maps",
                    out / "ilc",
                    "--mask",
                    out / "sky" / "mask.fits",
                    "--out",
                    mdir,
                    "--config",
                    path,
                    *q,
                ]
            ),
            log,
        )
        results[name] = json.loads((mdir / "measurement.json").read_text())

    # 3. templates for the measurement's filter and bins
    m = results["baseline"]
    with np.load(out / "ilc" / "ilc_spectra.npz", allow_pickle=False) as z:
        np.savez(out / "configs" / "cltot_mv.npz", cl_tot=z["cl_tot_mv"])
    tcfg = {
        "filter": {
            "lmin": m["config"]["lmin"],
            "lmax": m["config"]["lmax"],
            "cltot": str(out / "configs" / "cltot_mv.npz"),
        },
        "L_edges": m["L_edges"],
    }
    tpath = out / "configs" / "templates.yaml"
    tpath.write_text(yaml.safe_dump(tcfg))
    grid = out / "templates" / "ksz_grid.npz"
    _step("templates", grid, lambda: _cli(["templates", "ksz", "--config", tpath, "--out", grid, *q]), log)

    # foreground-bias templates of the sky's own residual foregrounds, for both
    # measurements' filters (module doc), and the likelihood tables made from them
    fg_dir = out / "templates_foreground"
    fg_cfg = _foreground_config(out, results)
    fg_yaml = out / "configs" / "templates_foreground.yaml"
    fg_yaml.write_text(yaml.safe_dump(fg_cfg, sort_keys=False))
    fg_npz = fg_dir / "foreground.npz"

    def foreground_step():
        fg_dir.mkdir(exist_ok=True)
        if not fg_npz.exists():  # resumes after the template if the tables were not written
            _cli(["templates", "foreground", "--config", fg_yaml, "--out", fg_npz, *q])
        _foreground_tables(fg_dir, fg_npz, results, out)

    _step("templates (foreground)", fg_dir / "foreground.json", foreground_step, log)
    fg = json.loads((fg_dir / "foreground.json").read_text())

    # 4. likelihoods, sampling, report: the amplitude of the kSZ template at the fiducial
    # history (the headline limit), and (z_mid, Δz) at unit amplitude
    meas_file = str(out / "measure_baseline" / "measurement.json")
    sampler = {
        "walkers": preset["sample"]["walkers"],
        "max_steps": preset["sample"]["max_steps"],
        "seed": seed,
    }
    fid = {"z_mid": {"fixed": 10.0}, "dz": {"fixed": 2.8}}  # Δz_90 = 1.34 × (z_10 − z_90 = 2.1)
    # the foreground bias: the baseline's template table × A_fg, A_fg ~ N(1, σ²) (module doc)
    fg_comp = {"name": "foregrounds", "template": {"table": fg["tables"]["baseline"]}, "amplitude": "A_fg"}
    fg_prior = {"A_fg": {"gauss": [1.0, FG_PRIOR_SIGMA]}}
    likelihoods = {
        "amplitude": {
            "measurement": meas_file,
            "covariance": {"correction": "hartlap"},
            "components": [{"name": "ksz", "template": {"grid": str(grid)}, "amplitude": "A_kSZ"}, fg_comp],
            "params": {"A_kSZ": {"uniform": [0.0, 2.0e4]}, **fg_prior, **fid},
            "sampler": sampler,
        },
        "reionization": {
            "measurement": meas_file,
            "covariance": {"correction": "hartlap"},
            "components": [{"name": "ksz", "template": {"grid": str(grid)}}, fg_comp],
            "params": {"z_mid": {"uniform": [6.0, 12.0]}, "dz": {"uniform": [1.0, 7.0]}, **fg_prior},
            "sampler": sampler,
        },
    }
    for name, lik in likelihoods.items():
        lpath = out / "configs" / f"likelihood_{name}.yaml"
        lpath.write_text(yaml.safe_dump(lik, sort_keys=False))
        cdir = out / f"chains_{name}"
        _step(
            f"sample ({name})",
            cdir / "summary.json",
            lambda lpath=lpath, cdir=cdir: _cli(["sample", "--likelihood", lpath, "--out", cdir, *q]),
            log,
        )
    _step(
        "report",
        out / "report.md",
        lambda: _cli(["report", "--chains", out / "chains_amplitude", "--out", out / "report.md"]),
        log,
    )
    summary = json.loads((out / "chains_amplitude" / "summary.json").read_text())
    amp = summary["params"]["A_kSZ"]
    from ..inference.templates import read_table

    fg_base = read_table(fg["tables"]["baseline"], column="clkk")[1]
    fit = _amplitude_fit(m, grid)
    fit_fg = _amplitude_fit(m, grid, subtract=fg_base)
    res = {
        "out": str(out),
        "fast": fast,
        "injection": injection,
        "pksz_power_boost": boost,
        "L_centers": m["L_centers"],
        "clkk": m["clkk"],
        "clkk_err": m["clkk_err"],
        "amplitude_fit": fit,
        "amplitude_fit_fg_subtracted": fit_fg,
        "foreground": {"template": str(fg_npz), "table": fg["tables"]["baseline"],
                       # the GLS amplitude of the table itself: A_kSZ(GLS) less that with
                       # the template subtracted
                       "delta_A_kSZ": fit["value"] - fit_fg["value"], "prior_A_fg": [1.0, FG_PRIOR_SIGMA],
                       "realisation": fg["realisation"]},
        "A_fg_mean": summary["params"].get("A_fg", {}).get("mean"),
        "A_kSZ_upper_95": amp.get("upper_95"),
        "A_kSZ_mean": amp.get("mean"),
        "converged": summary.get("converged"),
        "report": str(out / "report.md"),
        "steps": log,
        "elapsed_s": round(time.time() - t_start, 1),
    }
    (out / "demo_summary.json").write_text(json.dumps(res, indent=1))
    return res


def _foreground_config(out: Path, results: dict) -> dict:
    """``ksztri templates foreground`` config: the sky's own realisation (``data``), and
    every measurement's estimator and filter (legs, hardening, ℓ range, L bins, Fourier
    mask, band, C^pkSZ; C^tot from the ILC run the measurements read)."""
    keys = ("lmin", "lmax", "L_edges", "band", "fourier_mask")
    ref = results["baseline"]["config"]
    for name, m in results.items():
        c = m["config"]
        diff = [k for k in keys if c[k] != ref[k]] + (["filter.pksz"] if c["filter"]["pksz"] != ref["filter"][
            "pksz"] else [])
        if diff:
            raise ValueError(f"measurement {name} has another filter ({diff[0]}) than the baseline")
    return {
        "data": {"sky": str(out / "sky"), "sources": str(out / "sources"), "ilc": str(out / "ilc")},
        **{k: ref[k] for k in keys},
        "filter": {"pksz": ref["filter"]["pksz"], "cl_tot_file": str(out / "ilc" / "ilc_spectra.npz")},
        "estimators": [{"name": name, "legs": list(m["config"]["legs"]),
                        "hardening": m["config"]["hardening"]} for name, m in results.items()],
        "poisson": {"enabled": False},  # the analytic sub-threshold model: not used by the demo
    }


def _foreground_tables(fg_dir: Path, npz: Path, results: dict, out: Path) -> None:
    """Check each estimator's template against its measurement's filter (the estimator
    fingerprint), write the likelihood table ΔC_L^KK(total) / T_L on the measurement's
    bins (T_L: the transfer the measurement divided its C^KK by) and ``foreground.json``
    (written last: the step's marker)."""
    from ..flatsky.io import atomic_path
    from ..foregrounds.io import load_foreground_template
    from ..theory.template_io import write_csv_template

    tables, dA = {}, {}
    for name, m in results.items():
        t = load_foreground_template(npz, name, expect={"fingerprint": m["fingerprint"]})
        if not np.allclose(t.L_centers, m["L_centers"], rtol=1e-9):
            raise ValueError(f"{npz}: the template's L bins are not those of measurement {name}")
        transfer = np.asarray(m["transfer"], float)
        d = np.asarray(t.dclkk["total"], float) / transfer
        prov = {"convention": "unit", "what": "foreground bias ΔC_L^KK (total) / T_L for the likelihood",
                "template": str(npz), "estimator": name, "component": "total",
                "measurement": str(out / f"measure_{name}" / "measurement.json"),
                "fingerprint": m["fingerprint"], "seeds": t.provenance.get("seeds")}
        path = fg_dir / f"dclkk_{name}.csv"
        write_csv_template(path, {"L": t.L_centers, "clkk": d, "dclkk": t.dclkk["total"],
                                  "transfer": transfer}, json.dumps(prov))
        tables[name] = str(path)
        dA[name] = float(t.delta_A["total"])
    info = {
        "template": str(npz),
        "component": "total",
        "realisation": "the demo's own sky (its seed, its source/cluster models and ILC weights): "
                       "the same realisation as the data",
        "tables": tables,
        "delta_A_kSZ": dA,  # the file's ΔA (diagonal weights, no transfer): docs/foregrounds.md
        "likelihood": {"component": "foregrounds", "amplitude": "A_fg",
                       "prior": {"gauss": [1.0, FG_PRIOR_SIGMA]}},
    }
    with atomic_path(fg_dir / "foreground.json") as tmp:
        Path(tmp).write_text(json.dumps(info, indent=1))


def _amplitude_fit(m: dict, grid_path: Path, subtract=None) -> dict:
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
    return {"value": float(t @ icov @ c) / f, "sigma": f**-0.5, "template": "grid at z_mid=10, dz_90=2.8"}


def format_summary(res: dict) -> str:
    kind = "fast" if res["fast"] else "default"
    lines = [f"ksztri demo ({kind}) -> {res['out']}  [{res['elapsed_s']:.0f} s]"]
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
            f"A_kSZ < {res['A_kSZ_upper_95']:.1f} at 95% (MCMC, fiducial history; {fgtxt}"
            f"converged: {res['converged']})"
        )
    if res["pksz_power_boost"]:
        lines.append(
            f"note: the injection raises the sky's patchy-kSZ power {res['pksz_power_boost']:.0f}× "
            "over the filter's (τ kept small), so that it is detectable on this patch"
        )
    lines.append(f"report: {res['report']}")
    return "\n".join(lines)
