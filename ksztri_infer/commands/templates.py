"""Tabulate theory C_L^KK templates.

``ksztri templates ksz --config FILE --out FILE.npz`` tabulates the reionization C_L^KK
over the config's (z_mid, Δz[, A_z]) grid, plus the late-time kSZ C_L^KK, for the
config's filter and L bins (schema: ``ksztri_infer.theory.templates.TEMPLATE_SCHEMA``;
every key has a default, so an empty config gives the shipped default grid).
``ksztri templates fiducial --config FILE --out FILE.csv`` writes the fiducial template
(finely sampled in L) as CSV. ``ksztri templates foreground --config FILE --out FILE.npz``
builds the foreground-bias templates ΔC_L^KK per component from simulated skies
(``docs/foregrounds.md``). The files carry a provenance header: the command as it
was given (its own arguments), the full config, the model description. Bad config
values, unreadable files and unwritable outputs end with one line and exit code 2.
"""

from __future__ import annotations

import shlex
import sys


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="templates_command", metavar="<kind>")
    for name, helptext in (
        ("ksz", "grid of reionization C^KK over (z_mid, dz[, a_z]) + late-time C^KK (npz)"),
        ("fiducial", "the fiducial (A16-like) C^KK, finely sampled in L (csv)"),
        ("foreground", "foreground-bias ΔC^KK per component from simulated skies (npz)"),
    ):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--config", default=None, help="YAML config (default: all defaults)")
        p.add_argument("--out", required=True, help="output file")
        p.add_argument("--quiet", action="store_true", help="no progress output")


def _load(path):
    from ..config import load_yaml

    return {} if path is None else load_yaml(path)


def command_line(args) -> str:
    """This command's own argv, rebuilt from the parsed arguments (not the process's)."""
    parts = ["ksztri", "templates", args.templates_command]
    if args.config is not None:
        parts += ["--config", str(args.config)]
    parts += ["--out", str(args.out)]
    if args.quiet:
        parts.append("--quiet")
    return shlex.join(parts)


def run(args) -> int:
    from ..outputs import check_writable

    kind = getattr(args, "templates_command", None)
    if kind is None:
        raise ValueError("choose a template kind: ksz, fiducial or foreground (see --help)")
    check_writable(args.out, "file")
    if kind in ("ksz", "foreground") and not str(args.out).endswith(".npz"):
        raise ValueError(f"--out must end in .npz, got {args.out}")
    try:
        return _run(args, kind)
    except OSError as exc:  # missing config, unwritable --out: one line, exit 2
        raise ValueError(f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": ")) from exc


def _run(args, kind) -> int:
    import numpy as np

    from ..locking import output_lock
    from ..theory.templates import KSZTemplateModel

    cfg = _load(args.config)
    command = command_line(args)
    if kind == "foreground":
        return _run_foreground(args, cfg, command)
    model = KSZTemplateModel(cfg)
    if not np.isfinite(model.filter.n0_inv):
        raise ValueError("the filter normalisation N_0^{-1} is not finite; check filter.cltot")
    with output_lock(args.out, f"ksztri templates {kind}"):
        return _write_ksz(args, kind, model, command)


def _write_ksz(args, kind, model, command) -> int:
    """``ksztri templates ksz|fiducial`` once the config is valid and the output locked."""
    import numpy as np

    from ..theory.templates import make_grid, save_grid, write_fiducial

    def progress(i, n):
        if not args.quiet and sys.stderr.isatty():
            print(f"\rz_mid {i}/{n}", end="" if i < n else "\n", file=sys.stderr)

    if kind == "ksz":
        grid = make_grid(command=command, model=model, progress=progress)
        path = save_grid(args.out, grid)
        if not args.quiet:
            n_bad = int(np.sum(~grid["valid"]))
            print(f"wrote {path}: clkk_reion {grid['clkk_reion'].shape}, "
                  f"{grid['L_centers'].size} L bins, dz axis in {model.dz_convention}, "
                  f"{n_bad} node(s) flagged invalid")
        return 0
    path = write_fiducial(args.out, model, command=command)
    if not args.quiet:
        print(f"wrote {path}")
    return 0


def _run_foreground(args, cfg, command) -> int:
    """``ksztri templates foreground``: docs/foregrounds.md."""
    from ..foregrounds.config import validate_foreground_config
    from ..locking import output_lock

    validate_foreground_config(cfg)  # a bad config is refused before the lock is taken
    with output_lock(args.out, "ksztri templates foreground"):
        return _write_foreground(args, cfg, command)


def _write_foreground(args, cfg, command) -> int:
    """``ksztri templates foreground`` once the config is valid and the output locked."""
    from ..foregrounds.io import save_foreground_templates
    from ..foregrounds.templates import build_foreground_templates
    from .sources import _reuse_freed_memory

    _reuse_freed_memory()  # many short-lived full-resolution arrays, as in ksztri sources

    def progress(i, n):
        if not args.quiet and sys.stderr.isatty():
            print(f"\rsky {i}/{n}", end="" if i < n else "\n", file=sys.stderr)

    tpl = build_foreground_templates(cfg, progress=progress)
    path = save_foreground_templates(args.out, tpl, command=command)
    if not args.quiet:
        for e, rec in tpl["estimators"].items():
            print(f"{e}: ΔA_kSZ total {rec['components']['total']['delta_A']:.3g}")
        print(f"wrote {path} ({tpl['n_sims']} skies, {tpl['elapsed_s']} s)")
    return 0
