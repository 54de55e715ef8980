"""Measure the debiased C_L^KK from per-split ILC maps (``ksztri ilc`` output).

Reads ILC/<variant>/ilc_split<k>.fits and ILC/ilc_spectra.npz for the legs of the config,
and the apodized mask; writes, under --out: measurement.json (binned C_L^KK, covariance,
every bias term, normalisation convention and estimator fingerprint),
measurement_sims.npz (per-simulation spectra), plots (unless --no-plots) — all at once,
measurement.json last — and the resumable per-simulation cache under OUT/cache. Every
config key has a default (the paper's baseline); see docs/measurement.md. Under MPI
(executor.kind: mpi) run as `mpiexec -n N ksztri measure ...`: ranks share the
simulations, rank 0 writes. --list-cache lists the cache entries under OUT/cache (term,
key hash, size, results, whether the config uses them); --prune-cache removes those the
config does not use; neither measures.
"""

from __future__ import annotations

import sys


def add_arguments(p):
    p.add_argument("--config", default=None, help="YAML measurement config (default: the paper's baseline)")
    p.add_argument("--maps", default=None, help="ILC directory (ksztri ilc --out); required to measure")
    p.add_argument("--mask", default=None, help="apodized mask FITS (default: MAPS/mask.fits)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list-cache", action="store_true",
                   help="list the entries of OUT/cache (term, key hash, size, results, whether the config "
                   "uses them) and exit")
    p.add_argument("--prune-cache", action="store_true",
                   help="remove the entries of OUT/cache that the config does not use and exit")


def run(args) -> int:
    from pathlib import Path

    from ksztri_infer.config import load_yaml
    from ksztri_infer.measure.config import validate_measure_config
    from ksztri_infer.outputs import check_writable

    cfg = validate_measure_config(load_yaml(args.config) if args.config else None)
    if args.list_cache or args.prune_cache:
        return _cache_command(args, cfg)
    if args.maps is None:
        raise ValueError("--maps is required (except with --list-cache or --prune-cache)")
    check_writable(args.out, "folder")
    from ksztri_infer.measure.output import write_measurement
    from ksztri_infer.measure.pipeline import run_measurement

    mask = args.mask if args.mask else str(Path(args.maps) / "mask.fits")
    rank = 0
    if cfg.executor.kind == "mpi":
        from ksztri_infer.parallel import mpi_world

        rank = mpi_world()[1]
    with _lock(args.out, cfg):
        res = run_measurement(args.maps, mask, args.out, cfg, progress=not args.quiet and sys.stderr.isatty())
        if rank == 0:
            write_measurement(args.out, res, plots=not args.no_plots)
    if rank == 0:
        m = res["measurement"]
        print(
            f"C_L^KK in {len(m['L_centers'])} bins ({m['estimator']}, legs {'/'.join(m['legs'])}, "
            f"{'cross-split' if m['cross_only'] else 'coadd'}) -> {args.out}/measurement.json "
            f"[{m['elapsed_s']:.0f} s]"
        )
    return 0


def _lock(out, cfg):
    """The exclusive lock on ``out`` (ksztri_infer/locking.py), as a context manager.
    Under MPI rank 0 takes it and tells the other ranks, so that all refuse together."""
    from contextlib import ExitStack

    from ksztri_infer.locking import OutputLocked, output_lock

    stack = ExitStack()
    lock = output_lock(out, "ksztri measure")
    if cfg.executor.kind != "mpi":
        lock.acquire()
        stack.callback(lock.release)
        return stack
    from ksztri_infer.parallel import mpi_world

    try:
        comm, rank, _ = mpi_world()
    except ValueError:  # no mpi4py: one process (measuring then says what is missing)
        lock.acquire()
        stack.callback(lock.release)
        return stack
    error = None
    if rank == 0:
        try:
            lock.acquire()
            stack.callback(lock.release)
        except (ValueError, OSError) as exc:
            error = exc
    message = comm.bcast(None if error is None else str(error), root=0)
    if error is not None:
        raise error
    if message is not None:
        raise OutputLocked(message)
    return stack


def _cache_command(args, cfg) -> int:
    """--list-cache / --prune-cache (docs/measurement.md, "Resuming and parallel runs")."""
    from pathlib import Path

    from ksztri_infer.measure.cache import config_identity, list_entries, prune_entries
    from ksztri_infer.measure.pipeline import cache_in_use

    if args.list_cache and args.prune_cache:
        raise ValueError("give --list-cache or --prune-cache, not both")
    root = Path(args.out) / "cache"
    used = cache_in_use(args.out, cfg, args.maps, args.mask)
    if args.list_cache:
        entries = list_entries(root)
        for e in entries:
            print(e.describe(None if used is None else e.name in used))
        if not entries:
            print(f"no cache entries in {root}")
        return 0
    if used is None:
        raise ValueError(f"{root} holds no record of a run with this config: give --maps (and --mask) "
                         "to find the entries it uses, or run it once")
    with _lock(args.out, cfg):  # never prune while a run writes the cache
        removed = prune_entries(root, used, config_identity(cfg))
    for e in removed:
        print("removed " + e.describe(False))
    print(f"{len(removed)} unused cache entr{'y' if len(removed) == 1 else 'ies'} removed from {root}")
    return 0

