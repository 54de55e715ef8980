"""``ksztri <command>``: a thin dispatcher; every command calls the library.

Each command lives in ``ksztri_infer/commands/<name>.py`` with ``add_arguments(parser)``
and ``run(args) -> int``. Every failure is one line on stderr (``docs/conventions.md``,
"Bad input"): bad input (ValueError, including ConfigError and readers.InputError),
unusable paths (OSError: a missing input file, an unwritable ``--out``), a busy output
(locking.OutputLocked) and usage errors (a missing argument, a bad choice, an unknown
option) print ``ksztri <command>: error: …`` and exit with code 2; Ctrl-C exits with 130;
any other exception is a bug: one line ``ksztri <command>: internal error: …``, exit 1.
Warnings of the libraries are captured, not printed. ``KSZTRI_DEBUG=1`` (or ``ksztri
--debug <command> …``) shows the warnings and re-raises every exception with its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import warnings
from contextlib import contextmanager

from . import __version__

# name -> (module, one-line help); a command whose module is missing is not offered
COMMANDS = {
    "simulate": ("simulate", "simulate an ACT-DR6-like multi-frequency sky in splits"),
    "ilc": ("ilc", "harmonic ILC of multi-frequency split maps"),
    "sources": ("sources", "matched-filter source and cluster finding and subtraction"),
    "survey": ("survey", "survey inputs on CAR maps: Planck maps reprojected, the Galactic mask"),
    "measure": ("measure", "measure the debiased C_L^KK from maps"),
    "templates": ("templates", "tabulate theory C_L^KK templates"),
    "sample": ("sample", "MCMC over template amplitudes and reionization parameters"),
    "report": ("report", "upper limits and plots from chains"),
    "forecast": ("forecast", "Fisher forecast for an experiment"),
    "bench": ("bench", "time the core operations in units of one FFT"),
    "demo": ("demo", "run the whole chain on the built-in simulated sky"),
}

DEBUG_HINT = "set KSZTRI_DEBUG=1 or pass --debug for the traceback"


class UsageError(Exception):
    """An argparse usage error, raised instead of printing the usage block and exiting."""

    def __init__(self, prog: str, message: str):
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line (``ksztri <command>: error: …``);
    the sub-parsers argparse makes for the commands are of this class too."""

    def error(self, message):
        raise UsageError(self.prog, message)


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
    parser = _Parser(prog="ksztri", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"ksztri_infer {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show library warnings and the traceback of any error (as KSZTRI_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for name, mod, helptext in _available():
        p = sub.add_parser(name, help=helptext, description=(mod.__doc__ or helptext).strip())
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def debug_enabled(args=None) -> bool:
    """True with ``--debug`` or a ``KSZTRI_DEBUG`` other than empty, ``0``, ``false``, ``no``."""
    env = os.environ.get("KSZTRI_DEBUG", "").strip().lower()
    return bool(getattr(args, "debug", False)) or env not in ("", "0", "false", "no", "off")


def _command_of(prog: str) -> str:
    """``ksztri <command>`` of a parser's prog (``ksztri templates ksz`` → ``ksztri templates``)."""
    return " ".join(prog.split()[:2])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:
            raise UsageError(f"ksztri {args.command}" if getattr(args, "command", None) else "ksztri",
                             f"unrecognized arguments: {' '.join(extra)}")
    except UsageError as exc:
        print(f"{_command_of(exc.prog)}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    if not getattr(args, "command", None):
        parser.print_help()
        return 1
    return _run_command(args)


def _run_command(args) -> int:
    """Run the command with the error policy of the module doc."""
    name = f"ksztri {args.command}"
    debug = debug_enabled(args)
    try:
        if debug:
            return int(args._run(args) or 0)
        with warnings.catch_warnings(), _quiet_workers():
            warnings.showwarning = _log_warning
            return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        if debug:
            raise
        return 130
    except (ValueError, OSError) as exc:  # ConfigError, InputError and OutputLocked included
        print(f"{name}: error: {_one_line(exc)}", file=sys.stderr)
        if debug:
            raise
        return 2
    except Exception as exc:
        if debug:
            raise
        print(f"{name}: internal error: {type(exc).__name__}: {_one_line(exc)} ({DEBUG_HINT})",
              file=sys.stderr)
        return 1


def _log_warning(message, category, filename, lineno, file=None, line=None):
    """``warnings.showwarning`` while a command runs: to the package's log (level DEBUG),
    not to stderr."""
    logging.getLogger("ksztri_infer.warnings").debug(
        "%s: %s (%s:%s)", category.__name__, message, filename, lineno)


@contextmanager
def _quiet_workers():
    """Worker processes a command starts (executor ``processes``) print no warnings either:
    ``PYTHONWARNINGS=ignore`` while the command runs, unless the user set it."""
    if "PYTHONWARNINGS" in os.environ:
        yield
        return
    os.environ["PYTHONWARNINGS"] = "ignore"
    try:
        yield
    finally:
        os.environ.pop("PYTHONWARNINGS", None)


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
