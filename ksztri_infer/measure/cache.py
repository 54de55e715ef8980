"""Per-simulation result cache: resumable, safe for many writers, never stale.

A term's results live in ``ROOT/<term>-<hash>/``, the hash being
:func:`ksztri_infer.config.config_hash` of everything the results depend on (estimator
fingerprints, simulation-set fingerprint, bins, the data's checksum where it enters).
The folder holds ``manifest.json`` (that key, readable) and one small ``<idx>.npz`` per
simulation (binned spectra, compact K modes), each written atomically: a killed run
leaves only whole files, a rerun skips them, and a changed input gets another folder.
Ranks or processes write disjoint indices, so no locking is needed.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ..config import config_hash

__all__ = ["ResultCache"]


class ResultCache:
    """The cache of one term (module doc)."""

    def __init__(self, root, term: str, key: dict):
        self.key = key
        self.hash = config_hash(key)
        self.dir = Path(root) / f"{term}-{self.hash}"
        self.dir.mkdir(parents=True, exist_ok=True)
        manifest = self.dir / "manifest.json"
        if not manifest.is_file():
            self._atomic_write(
                manifest, json.dumps({"term": term, "key": _jsonable(key)}, indent=1, sort_keys=True).encode()
            )

    def path(self, idx: int) -> Path:
        return self.dir / f"{int(idx):06d}.npz"

    def has(self, idx: int) -> bool:
        return self.path(idx).is_file()

    def missing(self, indices) -> list:
        return [int(i) for i in indices if not self.has(i)]

    def save(self, idx: int, **arrays) -> None:
        fd, tmp = tempfile.mkstemp(prefix=f".{int(idx):06d}.", suffix=".part.npz", dir=self.dir)
        os.close(fd)
        try:
            np.savez(tmp, **arrays)
            os.replace(tmp, self.path(idx))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def load(self, idx: int) -> dict:
        with np.load(self.path(idx), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    def _atomic_write(self, path: Path, blob: bytes) -> None:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return f"<array {obj.dtype} {obj.shape}>"
    if isinstance(obj, (np.integer, np.floating)):
        return obj.item()
    return obj if obj is None or isinstance(obj, (bool, int, float, str)) else str(obj)
