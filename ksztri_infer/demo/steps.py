"""The demo's steps runner and its analysis steps (``docs/demo.md``, the steps table).

Every step is one of the package's own commands (``ksztri simulate``, ``sources``,
``ilc``, ``measure``, ``templates ksz``, ``sample``, ``report``), run through
:func:`ksztri_infer.cli.main` with its own folder under OUT; a step is skipped when its
marker (its last output) exists, so a rerun resumes. :class:`DemoRun` holds the output
folder, the seed, the quiet flag and the log of steps (name, "ran"/"reused", seconds);
the configs each step reads are written to ``OUT/configs/`` first. The foreground-template
step is in :mod:`ksztri_infer.demo.foreground`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

__all__ = ["DemoRun", "cli", "simulate_sky", "preprocess", "measure", "ksz_templates",
           "likelihood_configs", "sample_and_report"]

#: the demo's two measurements: name → measurement-config overrides
MEASUREMENTS = (("baseline", {}), ("lensing_hardened", {"hardening": "lensing"}))


def cli(argv: list) -> None:
    """Run ``ksztri ARGV``; ValueError naming the command when it fails."""
    from ..cli import main

    rc = main([str(a) for a in argv])
    if rc != 0:
        raise ValueError(f"ksztri {' '.join(map(str, argv))} failed (exit {rc})")


@dataclass
class DemoRun:
    """One demo run: its output folder, seed, verbosity and the log of its steps."""

    out: Path
    seed: int = 0
    quiet: bool = False
    log: list = field(default_factory=list)
    t_start: float = field(default_factory=time.time)

    @property
    def q(self) -> list:
        """The ``--quiet`` flag passed on to the steps that take it."""
        return ["--quiet"] if self.quiet else []

    def step(self, name: str, marker: Path, fn) -> None:
        """Run ``fn`` unless ``marker`` exists; log the step as ran (seconds) or reused."""
        t0 = time.time()
        if marker.exists():
            self.log.append((name, "reused", 0.0))
            return
        fn()
        self.log.append((name, "ran", round(time.time() - t0, 1)))

    def write_config(self, name: str, cfg: dict, sort_keys: bool = True) -> Path:
        """Write ``OUT/configs/NAME`` (YAML) and return its path."""
        path = self.out / "configs" / name
        path.write_text(yaml.safe_dump(cfg, sort_keys=sort_keys))
        return path


def simulate_sky(run: DemoRun, preset: dict, injection: float):
    """Step 1, ``ksztri simulate``: the preset's sky (with an injection if A > 0, module
    :mod:`ksztri_infer.demo.injection`). Returns the injection's power ratio b (or None)."""
    from ..config import merge
    from .injection import injection_files

    out = run.out
    sky_cfg = merge({"seed": run.seed}, preset["sky"])
    boost = None
    if injection > 0:
        over, boost = injection_files(out / "injection", injection, 20000)
        sky_cfg = merge(sky_cfg, over)
    (out / "configs").mkdir(exist_ok=True)
    sky_yaml = run.write_config("sky.yaml", sky_cfg)
    argv = ["simulate", "--config", sky_yaml, "--out", out / "sky", "--seed", run.seed, *run.q]
    run.step("simulate", out / "sky", lambda: cli(argv))
    return boost


def preprocess(run: DemoRun, preset: dict | None = None) -> None:
    """Steps 2–3: ``ksztri sources`` (find and subtract) and ``ksztri ilc``. On a CAR sky
    the source filters stop at the sky's ``lmax`` (``filter.lmax``): the maps hold no
    signal above it, and a filter to the pixels' band-limit would lower every flux; the
    ILC's ``lmax`` is the sky's where that is below the default 6000."""
    out = run.out
    argv = ["sources", "--maps", out / "sky", "--out", out / "sources"]
    ilc = ["ilc", "--maps", out / "sources", "--out", out / "ilc", *run.q]
    sky = (preset or {}).get("sky", {})
    if sky.get("geometry", {}).get("kind") == "car":
        argv += ["--config", run.write_config("sources.yaml", {"filter": {"lmax": int(sky["lmax"])}})]
        ilc += ["--config", run.write_config("ilc.yaml", {"lmax": float(min(6000, sky["lmax"]))})]
    run.step("sources", out / "sources", lambda: cli(argv))
    run.step("ilc", out / "ilc", lambda: cli(ilc))


def measure(run: DemoRun, preset: dict) -> dict:
    """Step 4, ``ksztri measure`` for each of :data:`MEASUREMENTS`; returns name → the
    parsed ``measurement.json``."""
    from ..config import merge

    out = run.out
    results = {}
    names = preset.get("measurements", [n for n, _ in MEASUREMENTS])
    for name, extra in (m for m in MEASUREMENTS if m[0] in names):
        cfg = merge({"executor": {"kind": "processes", "processes": 2}}, merge(preset["measure"], extra))
        path = run.write_config(f"measure_{name}.yaml", cfg)
        mdir = out / f"measure_{name}"
        argv = ["measure", "--maps", out / "ilc", "--mask", out / "ilc" / "mask.fits", "--out", mdir,
                "--config", path, *run.q]
        run.step(f"measure ({name})", mdir / "measurement.json", lambda argv=argv: cli(argv))
        results[name] = json.loads((mdir / "measurement.json").read_text())
    return results


def ksz_templates(run: DemoRun, m: dict) -> Path:
    """Step 5, ``ksztri templates ksz`` for measurement ``m``'s filter (the ILC's MV C^tot,
    ℓ range) and L bins; returns the grid's path."""
    out = run.out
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
    tpath = run.write_config("templates.yaml", tcfg)
    grid = out / "templates" / "ksz_grid.npz"
    run.step("templates", grid, lambda: cli(["templates", "ksz", "--config", tpath, "--out", grid, *run.q]))
    return grid


def likelihood_configs(meas_file: str, grid: Path, fg_table: str, sampler: dict) -> dict:
    """The two likelihood files (``docs/inference.md``): the amplitude of the kSZ template
    at the fiducial history (the headline limit), and (z_mid, Δz) at unit amplitude; both
    with the foreground table × A_fg, A_fg ~ N(1, σ²) (``docs/demo.md``)."""
    from .presets import FG_PRIOR_SIGMA

    fid = {"z_mid": {"fixed": 10.0}, "dz": {"fixed": 2.8}}  # Δz_90 = 1.34 × (z_10 − z_90 = 2.1)
    fg_comp = {"name": "foregrounds", "template": {"table": fg_table}, "amplitude": "A_fg"}
    fg_prior = {"A_fg": {"gauss": [1.0, FG_PRIOR_SIGMA]}}
    return {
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


def sample_and_report(run: DemoRun, preset: dict, grid: Path, fg_table: str) -> None:
    """Steps 7–8: ``ksztri sample`` for each likelihood of :func:`likelihood_configs`
    (on the baseline measurement), then ``ksztri report`` of the amplitude chains."""
    out = run.out
    meas_file = str(out / "measure_baseline" / "measurement.json")
    sampler = {
        "walkers": preset["sample"]["walkers"],
        "max_steps": preset["sample"]["max_steps"],
        "seed": run.seed,
        **{k: preset["sample"][k] for k in ("limit_atol",) if k in preset["sample"]},
    }
    for name, lik in likelihood_configs(meas_file, grid, fg_table, sampler).items():
        lpath = run.write_config(f"likelihood_{name}.yaml", lik, sort_keys=False)
        cdir = out / f"chains_{name}"
        run.step(f"sample ({name})", cdir / "summary.json",
                 lambda lpath=lpath, cdir=cdir: cli(["sample", "--likelihood", lpath, "--out", cdir, *run.q]))
    run.step("report", out / "report.md",
             lambda: cli(["report", "--chains", out / "chains_amplitude", "--out", out / "report.md"]))
