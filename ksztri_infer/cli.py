"""``ksztri <command>``: a thin dispatcher; every command calls the library.

Each command lives in ``ksztri_infer/commands/<name>.py`` with ``add_arguments(parser)``
and ``run(args) -> int``. Bad input (ValueError, including ConfigError) and unusable
paths (OSError: a missing input file, an unwritable ``--out``) end the program with exit
code 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__

# name -> (module, one-line help); a command whose module is missing is not offered
COMMANDS = {
    "simulate": ("simulate", "simulate an ACT-DR6-like multi-frequency sky in splits"),
    "ilc": ("ilc", "harmonic ILC of multi-frequency split maps"),
    "sources": ("sources", "matched-filter source and cluster finding and subtraction"),
    "measure": ("measure", "measure the debiased C_L^KK from maps"),
    "templates": ("templates", "tabulate theory C_L^KK templates"),
    "sample": ("sample", "MCMC over template amplitudes and reionization parameters"),
    "report": ("report", "upper limits and plots from chains"),
    "forecast": ("forecast", "Fisher forecast for an experiment"),
    "bench": ("bench", "time the core operations in units of one FFT"),
    "demo": ("demo", "run the whole chain on the built-in simulated sky"),
}


def _available():
    for name, (module, helptext) in COMMANDS.items():
        try:
            mod = importlib.import_module(f"ksztri_infer.commands.{module}")
        except ModuleNotFoundError as exc:
            if exc.name == f"ksztri_infer.commands.{module}":
                continue
            raise
        yield name, mod, helptext


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ksztri", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"ksztri_infer {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for name, mod, helptext in _available():
        p = sub.add_parser(name, help=helptext, description=(mod.__doc__ or helptext).strip())
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 1
    try:
        return int(args._run(args) or 0)
    except (ValueError, OSError) as exc:  # ConfigError is a ValueError
        print(f"ksztri {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (an OSError names its file and the reason)."""
    if isinstance(exc, OSError) and exc.strerror:
        files = [f for f in (exc.filename, exc.filename2) if f is not None]
        text = f"{exc.strerror}: {' -> '.join(map(str, files))}" if files else exc.strerror
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
