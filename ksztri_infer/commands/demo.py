"""Run the whole analysis on the built-in simulated sky (docs/demo.md).

simulate → sources → ILC → measure (baseline and lensing-hardened) → templates for that
filter (kSZ grid; foreground-bias ΔC^KK of the sky's own residual foregrounds) → MCMC
(with a foreground amplitude A_fg ~ N(1, 0.5²)) → report. Writes every step's folder
under --out (a rerun reuses finished steps) and prints the measured bins, the amplitude
fit (also with the foreground template subtracted), the 95% upper limit and where the
report is. --curved: the same on a CAR footprint of the sphere (docs/demo.md, "On the
sphere"). --fast: a 10°×10° patch and fewer simulations (the timings of both sizes
are in the README, "Set up"); --injection A: inject a patchy-kSZ C_L^KK of A times the
fiducial template; --seed N: the sky's and the simulations' seed.
"""

from __future__ import annotations


def add_arguments(p):
    p.add_argument("--out", default="ksztri_demo", help="output directory (default ./ksztri_demo)")
    p.add_argument("--fast", action="store_true", help="smaller patch, fewer simulations")
    p.add_argument("--curved", action="store_true",
                   help="the analysis on a CAR footprint (418 deg²; --fast: 36 deg², ℓ 1500–2500)")
    p.add_argument("--injection", type=float, default=0.0,
                   help="injected C^KK in units of the fiducial template (default 0: none)")
    p.add_argument("--seed", type=int, default=0, help="sky and simulation seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress output from the steps")


def run(args) -> int:
    from ksztri_infer.demo.run import format_summary, run_demo
    from ksztri_infer.outputs import check_writable

    check_writable(args.out, "folder")
    if args.injection < 0:
        raise ValueError(f"--injection must be ≥ 0, got {args.injection}")
    res = run_demo(args.out, fast=args.fast, injection=args.injection, seed=args.seed, quiet=args.quiet,
                   curved=args.curved)
    print(format_summary(res))
    return 0
