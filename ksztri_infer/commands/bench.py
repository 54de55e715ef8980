"""Time the core operations in units of one real 2D FFT of the grid.

Prints a table (or JSON with --json): the FFT time of an N×N grid (the unit) and, for a
K reconstruction, K normalisation, analytic N0, lensing normalisation, lensing-hardened
K and an M-split K set with its cross-only spectrum, the seconds, FFT units and number
of transforms each takes; and the time of one likelihood call (8 bins, grid templates).
With ``--curved`` the same run also times the curved-sky K estimator in SHT units
(``benchmarks/curved.py``, ``docs/sphere.md``): ``sht_unit_seconds``, ``k_recon_sht_units``,
``k_split_set_sht_units`` and ``k_norm_seconds`` (details under ``curved``).
"""

from __future__ import annotations


def add_arguments(p):
    p.add_argument("--grid", type=int, default=2048, help="grid side N in pixels (default 2048)")
    p.add_argument("--splits", type=int, default=4, help="number of splits (default 4)")
    p.add_argument("--res", type=float, default=0.5, help="pixel size in arcmin (default 0.5)")
    p.add_argument("--lmin", type=float, default=3000.0)
    p.add_argument("--lmax", type=float, default=4000.0)
    p.add_argument("--Lmax", type=float, default=None,
                   help="largest K multipole (default: lmax; with --curved the curved part uses the "
                        "measurement's default last L edge, 300)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--out", default=None, help="also write the JSON to this file")
    p.add_argument("--likelihood-only", action="store_true",
                   help="time only the template interpolator and one likelihood call (no FFTs)")
    p.add_argument("--curved", action="store_true",
                   help="also time the curved-sky (CAR, SHT) K estimator, side by side with the flat one")
    p.add_argument("--footprint", type=float, nargs=4, default=None, metavar=("DEC0", "DEC1", "RA0", "RA1"),
                   help="curved footprint in degrees (default 20x20 at the equator: -10 10 -10 10)")
    p.add_argument("--norm-lmax", type=int, default=5000,
                   help="lmax of the curved normalisation + N0 timing (default 5000)")


def run(args) -> int:
    from ksztri_infer.benchmarks.core import run_core_bench
    from ksztri_infer.outputs import check_writable, json_text, write_json

    if args.out:
        check_writable(args.out, "file")
    from ksztri_infer.benchmarks.likelihood import time_likelihood_call

    if args.likelihood_only:
        from ksztri_infer.theory.templates import time_template_interpolator

        res = {"template_interpolator_seconds": min(time_template_interpolator(n_calls=20000, seed=s)
                                                    for s in range(args.repeats))}
    else:
        res = run_core_bench(args.grid, args.splits, args.res, args.lmin, args.lmax, args.Lmax,
                             args.repeats)
        if args.curved:
            res.update(_curved(args))
    res["likelihood_call_seconds"] = time_likelihood_call()
    if args.out:
        write_json(args.out, res, indent=2, newline=True)
    if args.json:
        print(json_text(res, indent=2))
        return 0
    if not args.likelihood_only:
        print(f"grid {res['grid'][0]}x{res['grid'][1]} at {res['res_arcmin']}'  "
              f"(estimator work grid {res['work_grid'][0]}x{res['work_grid'][1]}, "
              f"l {res['lmin']:.0f}-{res['lmax']:.0f}, L <= {res['Lmax']:.0f})")
        print(f"FFT backend {res['fft_backend']} ({res['fft_threads']} threads): "
              f"one real FFT = {res['fft_seconds'] * 1e3:.2f} ms (the unit); "
              f"of the work grid {res['work_fft_seconds'] * 1e3:.2f} ms")
    print(f"C^KK template interpolator: {res['template_interpolator_seconds'] * 1e6:.1f} µs per "
          "evaluation (target < 20 µs)")
    print(f"likelihood (8 bins, grid templates, Hartlap): {res['likelihood_call_seconds'] * 1e6:.1f} µs "
          "per call (target ≤ 20 µs)")
    if args.likelihood_only:
        return 0
    print(f"{'operation':34s} {'seconds':>9s} {'FFT units':>10s} {'work units':>11s} {'transforms':>11s}")
    for name, v in res.items():
        if isinstance(v, dict) and "seconds" in v:
            print(f"{name:34s} {v['seconds']:9.4f} {v['fft_units']:10.2f} "
                  f"{v['work_fft_units']:11.2f} {v['transforms']:11d}")
    if "curved" in res:
        _print_curved(res["curved"])
    for name, v in res.items():
        if name.startswith("rdn0_simulation") and isinstance(v, dict):
            g = v["analysis_grid"]
            print(f"{name}: work units are FFTs of its analysis grid {g[0]}x{g[1]}; "
                  f"{v.get('pruned_transforms', 0)} of its transforms are pruned (low-L outputs)")
    return 0


_CURVED_KEYS = ("sht_unit_seconds", "k_recon_sht_units", "k_split_set_sht_units", "k_norm_seconds",
                "rdn0_simulation_sht_units")


def _curved(args) -> dict:
    """The curved-sky timings: the four headline keys at the top level, all under ``curved``."""
    from ksztri_infer.benchmarks.curved import DEFAULT_FOOTPRINT, run_curved_bench

    fp = DEFAULT_FOOTPRINT
    if args.footprint is not None:
        fp = (tuple(args.footprint[:2]), tuple(args.footprint[2:]))
    cur = run_curved_bench(args.lmin, args.lmax, args.Lmax, args.splits, args.repeats, fp, args.norm_lmax)
    out = {k: cur[k] for k in _CURVED_KEYS}
    out["curved"] = cur
    return out


def _print_curved(c: dict):
    fp = c["footprint_deg"]
    print(f"curved: footprint dec {fp['dec']} ra {fp['ra']} deg, work grid {c['work_grid'][0]}x"
          f"{c['work_grid'][1]} at {c['work_res_arcmin']:.3f}', l {c['lmin']:.0f}-{c['lmax']:.0f}, "
          f"L <= {c['Lmax']:.0f}, {c['sht_threads']} SHT threads")
    print(f"  one alm2map at lmax = {c['sht_unit_seconds'] * 1e3:.1f} ms (the SHT unit)")
    print(f"  K reconstruction (two legs): {c['k_recon_sht_units']:.2f} SHT units (target <= 2.5)")
    print(f"  4-split K set + cross spectrum: {c['k_split_set_sht_units']:.2f} SHT units (target <= 10)")
    print(f"  K normalisation + N0 at lmax {c['norm_lmax']}, L <= {c['norm_Lmax']:.0f}: "
          f"{c['k_norm_seconds']:.3f} s via KEstimator, {c['k_norm_1d_seconds']:.3f} s 1D (target <= 1 s)")
    r = c["rdn0_simulation"]
    print(f"  one RDN0 simulation index ({r['splits']} splits, analysis grid {r['analysis_grid'][0]}x"
          f"{r['analysis_grid'][1]} lmax {r['analysis_lmax']}): {c['rdn0_simulation_sht_units']:.1f} "
          f"SHT units, {r['transforms']} transforms (target <= 30)")
