"""Simulate an ACT-DR6-like multi-frequency sky in splits (the package's built-in default).

Writes DIR/maps/{channel}_split{k}.fits (μK_CMB, CAR WCS), DIR/mask.fits, DIR/hits.fits,
DIR/truth.json and DIR/truth_spectra.npz; with --preview also PNGs of the coadd maps and of
the component power spectra. Without --config the shipped default is used
(ksztri_infer/sky/data/default_sky.yaml: 20°×20° at 0.5′, ACT f090/f150 in 4 splits plus
Planck 217/353/545). A user config is merged over the default key by key. The sky model,
components, presets and outputs: docs/simulator.md.
"""

from __future__ import annotations

import sys


def add_arguments(parser) -> None:
    parser.add_argument("--config", default=None, help="YAML config (default: the shipped one)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=None, help="overrides the config seed")
    parser.add_argument("--preview", action="store_true", help="also write preview PNGs")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from ..locking import output_lock
    from ..outputs import check_writable
    from ..sky.simulator import SkySimulator, load_config

    check_writable(args.out, "folder")
    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed must be ≥ 0, got {args.seed}")
    sim = SkySimulator(load_config(args.config))
    with output_lock(args.out, "ksztri simulate"):
        truth = sim.run(args.out, seed=args.seed, preview=args.preview,
                        progress=not args.quiet and sys.stderr.isatty())
    print(f"wrote {len(truth['maps'])} maps to {args.out} in {truth['elapsed_s']:.1f} s "
          f"(seed {truth['seed']})")
    return 0
