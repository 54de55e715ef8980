"""Upper limits and report from chains.

``ksztri report --chains DIR --out report.md`` recomputes the marginal statistics from the
getdist chain files in DIR (written by ``ksztri sample``; the prior ranges give one-tail
limits for bounded parameters) and writes the report: limits as sentences, amplitude fits,
χ² and probability to exceed, convergence diagnostics.
"""

from __future__ import annotations


def add_arguments(p):
    p.add_argument("--chains", required=True, help="output folder of ksztri sample")
    p.add_argument("--out", required=True, help="report file (markdown)")
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from ..inference.report import rebuild_report
    from ..outputs import check_writable

    check_writable(args.out, "file")
    rebuild_report(args.chains, args.out)
    if not args.quiet:
        print(f"wrote {args.out}")
    return 0
