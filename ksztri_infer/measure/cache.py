"""Per-simulation result cache: resumable, safe for many writers, never stale.

A term's results live in ``ROOT/<term>-<hash>/``, the hash being
:func:`ksztri_infer.config.config_hash` of everything the results depend on (estimator
fingerprints, simulation-set fingerprint, bins, the data's checksum where it enters).
The folder holds ``manifest.json`` (that key, readable) and one small ``<idx>.npz`` per
simulation (binned spectra, compact K modes), each written atomically: a killed run
leaves only whole files, a rerun skips them, and a changed input gets another folder.
Ranks or processes write disjoint indices, so no locking is needed.

Each entry carries its own checksum (the sha256 of its arrays, :func:`entry_checksum`, in
the array ``__sha256__`` of the same file: written with it, so concurrent writers share
no file). An entry that does not load (truncated, bit-flipped, not a zip) or whose
checksum does not match is deleted, with one line on stderr, and counts as missing: the
loop that produces it recomputes it, and the result is the one an uninterrupted run
gives. Entries written before checksums existed are accepted when they load.

Folders of other configs accumulate. Each run records the folders its config uses in
``ROOT/runs/<identity>.json`` (:func:`record_run`; the identity is :func:`config_identity`,
the config's hash without ``executor``), so that :func:`list_entries` and
:func:`prune_entries` (``ksztri measure --list-cache`` / ``--prune-cache``,
``docs/measurement.md``, "Resuming and parallel runs") can tell the entries in use
without reading the maps.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import as_dict, config_hash
from ..outputs import atomic_path, write_json

__all__ = [
    "ResultCache", "CacheEntry", "entry_name", "config_identity", "record_run", "recorded_entries",
    "list_entries", "prune_entries", "RUNS", "CHECKSUM_KEY", "entry_checksum", "read_entry",
]

#: the sub-folder of the cache root holding the per-config records of the entries in use
RUNS = "runs"
#: the array of an entry holding the sha256 of its other arrays (:func:`entry_checksum`)
CHECKSUM_KEY = "__sha256__"


class ResultCache:
    """The cache of one term (module doc): ``get``/``has`` verify an entry (a damaged one
    is deleted, logged and reported missing), ``save`` writes one with its checksum."""

    def __init__(self, root, term: str, key: dict):
        self.key = key
        self.hash = config_hash(key)
        self.dir = Path(root) / f"{term}-{self.hash}"
        self.dir.mkdir(parents=True, exist_ok=True)
        manifest = self.dir / "manifest.json"
        if not manifest.is_file():
            write_json(manifest, {"term": term, "key": key}, sort_keys=True, describe_arrays=True,
                       default=str)

    def path(self, idx: int) -> Path:
        return self.dir / f"{int(idx):06d}.npz"

    def has(self, idx: int) -> bool:
        """Whether entry ``idx`` is there and whole (a damaged one is deleted: missing)."""
        return self.get(idx) is not None

    def missing(self, indices) -> list:
        return [int(i) for i in indices if not self.has(i)]

    def save(self, idx: int, **arrays) -> None:
        """Write entry ``idx`` (atomically) with the checksum of its arrays."""
        if CHECKSUM_KEY in arrays:
            raise ValueError(f"{CHECKSUM_KEY} is the cache's own array name")
        arrays = {k: np.asanyarray(v) for k, v in arrays.items()}
        digest = np.array(entry_checksum(arrays))
        with atomic_path(self.path(idx)) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays, **{CHECKSUM_KEY: digest})

    def get(self, idx: int) -> dict | None:
        """The arrays of entry ``idx``; None when it is missing or damaged — unreadable, or
        not matching its checksum — in which case it is deleted with one line on stderr
        (the loop then recomputes it). An entry without a checksum (written before
        checksums were) counts as whole when it loads."""
        p = self.path(idx)
        if not p.is_file():
            return None
        arrays, reason = read_entry(p)
        if arrays is None:
            p.unlink(missing_ok=True)
            print(f"cache: {self.dir.name}/{p.name} unreadable ({reason}), recomputed", file=sys.stderr,
                  flush=True)
        return arrays

    def load(self, idx: int) -> dict:
        """The arrays of entry ``idx``; ValueError when it is missing or was damaged."""
        arrays = self.get(idx)
        if arrays is None:
            raise ValueError(f"cache entry {self.path(idx)} is missing")
        return arrays


def entry_checksum(arrays: dict) -> str:
    """sha256 over the names, dtypes, shapes and bytes of ``arrays`` (in name order)."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def read_entry(path) -> tuple:
    """(arrays, None) of a whole cache entry, (None, reason) of a damaged one: a file NumPy
    or zipfile cannot read (truncated, bad CRC, not a zip), or a checksum that does not
    match its arrays."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError, EOFError, … of a damaged file
        return None, " ".join((str(exc) or type(exc).__name__).split())[:120]
    stored = arrays.pop(CHECKSUM_KEY, None)
    if stored is None:
        return arrays, None
    if stored.dtype.kind != "U" or stored.shape != () or str(stored) != entry_checksum(arrays):
        return None, "checksum mismatch"
    return arrays, None


# ------------------------------------------------------------------ entries in use, listing, pruning
def entry_name(term: str, key: dict) -> str:
    """The folder name ``<term>-<hash>`` of a term's cache with ``key``."""
    return f"{term}-{config_hash(key)}"


def config_identity(cfg) -> str:
    """The hash of a measurement config (object or mapping) without ``executor``, which
    changes no number: the name of its record under ``ROOT/runs/``."""
    plain = as_dict(cfg)
    return config_hash({k: v for k, v in plain.items() if k != "executor"})


def record_run(root, identity: str, entries: dict) -> None:
    """Record (atomically) that the config ``identity`` uses the folders ``entries``
    (``{term: folder name}``) of the cache ``root``."""
    write_json(Path(root) / RUNS / f"{identity}.json", {"config": identity, "entries": dict(entries)},
               sort_keys=True)


def recorded_entries(root, identity: str) -> dict | None:
    """``{term: folder name}`` recorded by the last run of config ``identity``, or None
    (also when the record is damaged: the next run of the config rewrites it)."""
    path = Path(root) / RUNS / f"{identity}.json"
    if not path.is_file():
        return None
    try:
        entries = json.loads(path.read_text())["entries"]
        return {str(k): str(v) for k, v in dict(entries).items()}
    except (OSError, ValueError, KeyError, TypeError):
        return None


@dataclass(frozen=True)
class CacheEntry:
    """One cache folder: its term, key hash, path, total size (bytes) and number of
    per-simulation results."""

    term: str
    hash: str
    path: Path
    size: int
    n_results: int

    @property
    def name(self) -> str:
        return self.path.name

    def describe(self, in_use: bool | None) -> str:
        """One line: term, key hash, size, results, whether the config uses it."""
        use = {True: "in use", False: "unused", None: "unknown"}[in_use]
        return f"{self.term:<10} {self.hash:<16} {_size(self.size):>10} {self.n_results:>6} results  {use}"


def list_entries(root) -> list:
    """The :class:`CacheEntry` of every ``<term>-<hash>`` folder (with a manifest) under
    ``root``, sorted by name; [] when there is no cache."""
    root = Path(root)
    if not root.is_dir():
        return []
    out = []
    for d in sorted(root.iterdir()):
        if not d.is_dir() or "-" not in d.name or not (d / "manifest.json").is_file():
            continue
        term, digest = d.name.rsplit("-", 1)
        files = [p for p in d.rglob("*") if p.is_file()]
        n = sum(1 for p in files if p.suffix == ".npz" and not p.name.startswith("."))
        out.append(CacheEntry(term, digest, d, sum(p.stat().st_size for p in files), n))
    return out


def prune_entries(root, keep, identity: str | None = None) -> list:
    """Remove every cache folder whose name is not in ``keep`` and the records of other
    configs than ``identity``; returns the removed :class:`CacheEntry` s."""
    keep = set(keep)
    removed = [e for e in list_entries(root) if e.name not in keep]
    for e in removed:
        shutil.rmtree(e.path)
    runs = Path(root) / RUNS
    if runs.is_dir():
        for rec in runs.glob("*.json"):
            if rec.stem != identity:
                rec.unlink()
    return removed


def _size(n: int) -> str:
    if n < 1024:
        return f"{n} B"
    for unit in ("KiB", "MiB", "GiB"):
        n /= 1024
        if n < 1024 or unit == "GiB":
            break
    return f"{n:.1f} {unit}"
