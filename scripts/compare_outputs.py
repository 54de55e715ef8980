"""Compare two runs' numbers bit for bit: every numeric key of two measurement.json (or
foreground.json / summary.json) files, and every array of two .npz files.

    python scripts/compare_outputs.py OLD NEW [OLD2 NEW2 ...]

Prints one line per file pair (identical, or the keys that differ with their largest
relative difference) and exits 1 if anything differs. Keys that only record the run
(elapsed times, versions, the config copy, paths) are reported but never fail.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

RECORD_ONLY = {"elapsed_s", "version", "config", "elapsed", "timing", "provenance", "path", "paths"}


def _numeric(v):
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return None
    return a


def _load(path: Path) -> dict:
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    return json.loads(path.read_text())


def compare(old: Path, new: Path) -> bool:
    a, b = _load(old), _load(new)
    bad, notes = [], []
    for k in sorted(set(a) | set(b)):
        if k not in a or k not in b:
            (notes if k in RECORD_ONLY else bad).append(f"{k}: only in {'new' if k in b else 'old'}")
            continue
        x, y = _numeric(a[k]), _numeric(b[k])
        if x is None or y is None or x.dtype == object:
            if a[k] != b[k] if not isinstance(a[k], np.ndarray) else not np.array_equal(a[k], b[k]):
                (notes if k in RECORD_ONLY else bad).append(f"{k}: differs")
            continue
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            rel = np.nanmax(np.abs(x - y) / np.maximum(np.abs(x), 1e-300)) if x.shape == y.shape else np.inf
            (notes if k in RECORD_ONLY else bad).append(f"{k}: max rel diff {rel:.3g}")
    status = "IDENTICAL" if not bad else "DIFFERENT"
    print(f"{status}  {old}  vs  {new}" + "".join(f"\n    {m}" for m in bad)
          + "".join(f"\n    (record only) {m}" for m in notes))
    return not bad


def main(argv) -> int:
    if len(argv) < 2 or len(argv) % 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    ok = [compare(Path(o), Path(n)) for o, n in zip(argv[::2], argv[1::2])]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
