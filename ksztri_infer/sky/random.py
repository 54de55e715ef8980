"""Random streams and Gaussian random fields for the simulator.

Streams are :func:`ksztri_infer.seeding.stream` (named, independent of process count
and draw order); Gaussian fields are :func:`ksztri_infer.flatsky.random.gaussian_harm`.
Both are re-exported here for the simulator's modules.
"""

from __future__ import annotations

from ..flatsky.random import gaussian_harm, white_harm
from ..seeding import stream

__all__ = ["stream", "white_harm", "gaussian_harm"]
