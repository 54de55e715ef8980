"""Angular units shared by the flat-sky modules (angles are in arcmin at the interface)."""

from __future__ import annotations

import numpy as np

__all__ = ["ARCMIN"]

ARCMIN = np.pi / (180.0 * 60.0)  # radians per arcmin
