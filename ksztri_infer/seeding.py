"""Named random streams: one seeding scheme for every random draw of the package.

Every draw comes from a ``numpy.random.Generator`` whose ``SeedSequence`` is
``SeedSequence(seed, spawn_key=(k1, k2, ...))``, with the keys derived from *names*
(component, channel, split, simulation index), never from the order or number of the
draws. Simulation ``i`` of a bias term is therefore the same draw on one process, on
many processes or on any number of MPI ranks, and it does not change when channels are
added, removed or reordered; different names or seeds give independent streams
(guaranteed by SeedSequence spawning). See ``docs/conventions.md`` ("Randomness").
"""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["stream", "stream_key"]


def _name_key(name) -> int:
    if isinstance(name, (bool, np.bool_)):
        raise ValueError(f"stream key must be a name or an index, got {name!r}")
    if isinstance(name, (int, np.integer)):
        if name < 0:
            raise ValueError(f"stream key must be ≥ 0, got {name}")
        return int(name)
    return zlib.crc32(str(name).encode()) + (1 << 32)  # disjoint from small integers


def stream_key(*names) -> tuple:
    """The SeedSequence spawn key of the stream ``names``."""
    return tuple(_name_key(n) for n in names)


def stream(seed: int, *names) -> np.random.Generator:
    """Generator for the stream ``names`` (e.g. ``("noise", "f090", 2)``) of ``seed``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    ss = np.random.SeedSequence(int(seed), spawn_key=stream_key(*names))
    return np.random.Generator(np.random.PCG64(ss))
