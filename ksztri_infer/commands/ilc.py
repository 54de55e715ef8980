"""Harmonic ILC of multi-frequency split maps (minimum variance and tSZ/CIB-nulled).

Reads DIR/maps/{channel}_split{k}.fits (as `ksztri simulate` writes them) and DIR/mask.fits,
and writes, under --out: {variant}/ilc_split{k}.fits (beam-deconvolved ILC maps of the
masked splits, μK_CMB), ilc_weights.npz, ilc_spectra.npz (channel covariances, each
variant's total C^tot for the K filter and its noise), ilc.json, and with --plots the
weights and the ILC noise against each channel's. Method: docs/preprocess.md ("Harmonic ILC").
"""

from __future__ import annotations

import sys


def add_arguments(p):
    p.add_argument("--config", default=None, help="YAML ILC config (default: built-in defaults)")
    p.add_argument("--maps", required=True, help="directory with maps/{channel}_split{k}.fits")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--plots", action="store_true", help="also write PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from ksztri_infer.config import load_yaml
    from ksztri_infer.locking import output_lock
    from ksztri_infer.outputs import check_writable
    from ksztri_infer.preprocess.ilc_maps import load_ilc_config, run_ilc

    check_writable(args.out, "folder")
    cfg = load_yaml(args.config) if args.config else None
    load_ilc_config(cfg)  # a bad config is refused before the lock is taken
    with output_lock(args.out, "ksztri ilc"):
        res = run_ilc(args.maps, args.out, cfg, plots=args.plots,
                      progress=not args.quiet and sys.stderr.isatty())
    s = res["summary"]
    print(f"ILC of {len(s['channels'])} channels x {s['n_splits']} splits -> {args.out} "
          f"({', '.join(s['variants'])})")
    return 0
