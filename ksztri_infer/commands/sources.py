"""Find point sources (matched filter, S/N > 4) and tSZ clusters (multi-frequency matched filter,
S/N > 5) in multi-frequency split maps, subtract their beam-convolved models, optionally fill
small holes at the brightest by constrained realisations.

Reads MAPS/maps/{channel}_split{k}.fits (as `ksztri simulate` writes them) and writes OUT/maps/
with the same names, OUT/point_sources.fits and OUT/clusters.fits (tables with units),
OUT/holes.fits (when holes are on), OUT/sources_summary.json and with --plots
OUT/sources_snr.png. Nothing is left in OUT when the run fails. Config keys: see
ksztri_infer/preprocess/source_pipeline.py (SCHEMA); without --config the defaults are used.
Method: docs/preprocess.md.
"""

from __future__ import annotations

import os


def add_arguments(parser) -> None:
    parser.add_argument("--config", default=None, help="YAML config (default: built-in defaults)")
    parser.add_argument("--maps", required=True, help="input folder (with maps/ inside, or the maps)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--plots", action="store_true", help="also write a PNG of the S/N maps")


def _reuse_freed_memory() -> None:
    """Ask glibc to serve large arrays from its heap and keep freed memory for reuse.

    The pipeline allocates thousands of short-lived 2400² arrays; by default each is a
    fresh mmap whose pages fault in on first touch (a third of the run's time was system
    time). Process-wide, results unchanged; silently skipped where glibc is not present.
    """
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
        libc.mallopt(m_mmap_threshold, ctypes.c_int(1 << 30))
        libc.mallopt(m_trim_threshold, ctypes.c_int((1 << 31) - 1))
        libc.mallopt(m_top_pad, ctypes.c_int(1 << 28))
    except (OSError, AttributeError):
        pass


def run(args) -> int:
    from ..locking import output_lock
    from ..outputs import check_writable

    check_writable(args.out, "folder")
    os.environ.setdefault("KSZTRI_FFTW_EFFORT", "FFTW_ESTIMATE")
    _reuse_freed_memory()
    from ..preprocess.source_pipeline import load_sources_config, run_sources

    load_sources_config(args.config)  # a bad config is refused before the lock is taken
    with output_lock(args.out, "ksztri sources"):
        summary = run_sources(args.config, args.maps, args.out, plots=args.plots)
    ns = ", ".join(f"{c}: {n}" for c, n in summary["n_point_sources"].items())
    print(f"sources ({ns}); {summary['n_clusters']} clusters; {summary['n_holes']} holes; "
          f"wrote {args.out} in {summary['elapsed_s']:.1f} s")
    return 0
