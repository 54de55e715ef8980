"""Reading the getdist chain files of a run folder with the package's own readers.

(docs/inference.md, "Outputs".) ``ksztri sample`` writes ``chain.txt`` (weight, −ln
posterior, one column per parameter), ``chain.paramnames`` (``name[*]<TAB>label``, ``*``
for derived parameters) and ``chain.ranges`` (``name lower upper``, ``N`` for no bound).
:func:`read_chain_files` reads and checks the three (numbers, finiteness, matching columns,
lower < upper, samples inside their ranges) and :func:`chain_mcsamples` builds getdist's
``MCSamples`` from those arrays exactly as ``getdist.loadMCSamples`` builds it from the
files (same arrays, same settings, so the same statistics), without ever touching
getdist's sample cache: a ``*.py_mcsamples`` pickle beside the chains or in getdist's
cache folder is never read (no pickle is loaded, and a cache cannot serve stale numbers
after the chain files change). Every problem is one
:class:`~ksztri_infer.readers.InputError` naming the file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..readers import InputError, load_array

__all__ = ["ChainFiles", "read_chain_files", "chain_mcsamples", "ROOT"]

ROOT = "chain"
#: relative tolerance of the samples-inside-their-ranges check (chain.txt has 11 digits)
_RANGE_RTOL = 1e-8


@dataclass(frozen=True)
class ChainFiles:
    """The checked contents of a run folder's chain files.

    ``lines``: the non-empty lines of ``chain.paramnames`` (getdist parses them itself);
    ``names``: the parameter names in column order; ``derived``: those marked ``*``;
    ``ranges``: name → [lower or None, upper or None]; ``data``: the ``chain.txt`` table
    (n_samples, 2 + n_params)."""

    folder: Path
    lines: tuple
    names: tuple
    derived: frozenset
    ranges: dict
    data: np.ndarray


def _file(folder: Path, ext: str) -> Path:
    p = folder / f"{ROOT}{ext}"
    if not p.is_file():
        raise InputError(f"{folder} has no {ROOT}{ext} (run ksztri sample --out {folder} first)")
    return p


def _text(path: Path) -> list:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path} is not a text file ({exc.reason} at byte {exc.start})") from None
    return [ln.strip() for ln in text.splitlines() if ln.strip()]


def read_paramnames(path: Path) -> tuple[tuple, tuple, frozenset]:
    """(lines, names, derived names) of a ``.paramnames`` file."""
    lines = _text(path)
    if not lines:
        raise InputError(f"{path} names no parameter")
    names, derived = [], set()
    for i, ln in enumerate(lines):
        raw = ln.split(None, 1)[0]
        name = raw.strip("*")
        if not name.isidentifier():
            raise InputError(f"{path} line {i + 1}: {raw!r} is not a parameter name")
        if name in names:
            raise InputError(f"{path}: parameter {name!r} is listed twice")
        names.append(name)
        if raw.endswith("*"):
            derived.add(name)
    return tuple(lines), tuple(names), frozenset(derived)


def _bound(tok: str, path: Path, name: str):
    if tok == "N":
        return None
    try:
        v = float(tok)
    except ValueError:
        raise InputError(f"{path}: the range of {name} has {tok!r}, not a number or N") from None
    if math.isnan(v):
        raise InputError(f"{path}: the range of {name} is NaN")
    return None if math.isinf(v) else v


def read_ranges(path: Path, names) -> dict:
    """name → [lower or None, upper or None] of a ``.ranges`` file (lower < upper)."""
    out = {}
    for i, ln in enumerate(_text(path)):
        tok = ln.split()
        if len(tok) != 3:
            raise InputError(f"{path} line {i + 1}: expected 'name lower upper', got {ln[:60]!r}")
        name = tok[0]
        if name not in names:
            raise InputError(f"{path}: parameter {name!r} is not in {ROOT}.paramnames")
        lo, hi = _bound(tok[1], path, name), _bound(tok[2], path, name)
        if lo is not None and hi is not None and not lo < hi:
            raise InputError(f"{path}: the range of {name} needs lower < upper, got [{lo:g}, {hi:g}]")
        out[name] = [lo, hi]
    return out


def _check_table(path: Path, data: np.ndarray, names, ranges) -> None:
    if data.ndim != 2 or data.shape[0] < 2:
        raise InputError(f"{path} holds {data.shape[0] if data.ndim == 2 else data.size} sample(s): "
                         "too few for marginal statistics")
    if data.shape[1] != 2 + len(names):
        raise InputError(f"{path} has {data.shape[1]} columns, {ROOT}.paramnames names {len(names)} "
                         f"parameters (needs weight, -ln posterior and {len(names)} columns)")
    bad = ~np.isfinite(data)
    if np.any(bad):
        r, c = (int(v) for v in np.argwhere(bad)[0])
        what = "the weight" if c == 0 else "-ln posterior" if c == 1 else names[c - 2]
        raise InputError(f"{path}: {what} is not finite in row {r + 1}")
    if np.any(data[:, 0] < 0) or not np.any(data[:, 0] > 0):
        raise InputError(f"{path}: the weights (column 1) must be ≥ 0 with at least one > 0")
    for j, n in enumerate(names):
        x = data[:, 2 + j]
        if np.ptp(x) == 0:
            raise InputError(f"{path}: parameter {n} has the same value in every sample")
        lo, hi = ranges.get(n, [None, None])
        finite = [abs(v) for v in (lo, hi) if v is not None]
        tol = _RANGE_RTOL * max(finite + ([hi - lo] if len(finite) == 2 else []) + [1e-300])
        if (lo is not None and x.min() < lo - tol) or (hi is not None and x.max() > hi + tol):
            raise InputError(f"{path}: samples of {n} ({x.min():.6g}..{x.max():.6g}) lie outside its "
                             f"range in {ROOT}.ranges [{_fmt(lo)}, {_fmt(hi)}]: the files are not of one run")


def _fmt(v) -> str:
    return "N" if v is None else f"{v:.6g}"


def read_chain_files(chains_dir) -> ChainFiles:
    """The checked chain files of a run folder (module doc)."""
    folder = Path(chains_dir)
    if not folder.is_dir():
        raise InputError(f"chains folder {folder} does not exist")
    txt, pnames, rfile = _file(folder, ".txt"), _file(folder, ".paramnames"), _file(folder, ".ranges")
    lines, names, derived = read_paramnames(pnames)
    ranges = read_ranges(rfile, names)
    data = np.atleast_2d(load_array(txt, "chain file"))  # as getdist's loadNumpyTxt reads it
    _check_table(txt, data, names, ranges)
    return ChainFiles(folder, lines, names, derived, ranges, data)


def chain_mcsamples(files: ChainFiles, settings=None):
    """getdist ``MCSamples`` of the chain files, as ``loadMCSamples(root, settings=settings,
    no_cache=True)`` would build it, but from arrays: no file of getdist's is read or written."""
    import contextlib
    import io

    from getdist import MCSamples
    from getdist.paramnames import ParamInfo, ParamNames

    pn = ParamNames()
    pn.names = [ParamInfo(ln) for ln in files.lines]
    d = files.data
    with contextlib.redirect_stdout(io.StringIO()):  # getdist's 'Removed no burn in'
        mc = MCSamples(names=pn, ranges=dict(files.ranges), settings=dict(settings or {}))
        mc.readChains([d[:, 2:]], weights=[d[:, 0]], loglikes=[d[:, 1]])
    return mc
