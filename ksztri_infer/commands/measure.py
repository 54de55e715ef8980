"""Measure the debiased C_L^KK from per-split ILC maps (``ksztri ilc`` output).

Reads ILC/<variant>/ilc_split<k>.fits and ILC/ilc_spectra.npz for the legs of the config,
and the apodized mask; writes, under --out: measurement.json (binned C_L^KK, covariance,
every bias term, normalisation convention and estimator fingerprint),
measurement_sims.npz (per-simulation spectra), plots (unless --no-plots), and the
resumable per-simulation cache under OUT/cache. Every config key has a default (the
paper's baseline); see docs/measurement.md. Under MPI (executor.kind: mpi) run as
`mpiexec -n N ksztri measure ...`: ranks share the simulations, rank 0 writes.
"""

from __future__ import annotations

import sys


def add_arguments(p):
    p.add_argument("--config", default=None, help="YAML measurement config (default: the paper's baseline)")
    p.add_argument("--maps", required=True, help="ILC directory (ksztri ilc --out)")
    p.add_argument("--mask", default=None, help="apodized mask FITS (default: MAPS/mask.fits)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from pathlib import Path

    from ksztri_infer.config import load_yaml
    from ksztri_infer.measure.output import write_measurement
    from ksztri_infer.measure.pipeline import run_measurement

    cfg = load_yaml(args.config) if args.config else None
    mask = args.mask if args.mask else str(Path(args.maps) / "mask.fits")
    res = run_measurement(args.maps, mask, args.out, cfg, progress=not args.quiet and sys.stderr.isatty())
    rank = 0
    if res["measurement"]["config"]["executor"]["kind"] == "mpi":
        from ksztri_infer.parallel import mpi_world

        rank = mpi_world()[1]
    if rank == 0:
        write_measurement(args.out, res, plots=not args.no_plots)
        m = res["measurement"]
        print(
            f"C_L^KK in {len(m['L_centers'])} bins ({m['estimator']}, legs {'/'.join(m['legs'])}, "
            f"{'cross-split' if m['cross_only'] else 'coadd'}) -> {args.out}/measurement.json "
            f"[{m['elapsed_s']:.0f} s]"
        )
    return 0
