"""SHTs of band footprints whose rows are whole rings, straight through ducc0
(``docs/sphere.md``, "Curved measurement cost").

A CAR footprint that spans all RA (an ACT- or SO-like band) has rows that are complete
iso-latitude rings: ducc0 reads and writes them in place (``ringstart`` per row,
``pixstride`` ±1 as the RA runs, ``phi0`` the RA of the first pixel in ducc's direction).
pixell's ``map2alm``/``alm2map`` first copy every map into a flipped buffer and, with ring
weights, copy it once more; on a full-survey map at 0.5′ (3.6 GB in float64) those copies
are most of the peak memory. Same sums, same numbers (tests/test_sphere_measure_cost.py).
"""

from __future__ import annotations

import numpy as np

from . import alm as almlib
from . import footprint as fp
from .quadrature import sht_threads

__all__ = ["whole_rings", "ring_adjoint", "ring_synthesis"]


def whole_rings(geometry) -> bool:
    """Whether a band footprint's rows are whole rings (it spans 360° of RA)."""
    step = abs(float(geometry.wcs.wcs.cdelt[0]))
    return (not geometry.fullsky) and abs(geometry.shape[1] * step - 360.0) < 1e-6 * step


def _rings(geometry) -> dict:
    """ducc0's ring description of the rows (cached on the geometry)."""
    info = geometry.__dict__.get("_ring_info")
    if info is None:
        dec, ra = fp.pixel_centres(geometry.shape, geometry.wcs)
        ny, nx = geometry.shape
        rows = np.arange(ny, dtype=np.uint64) * np.uint64(nx)
        down = float(geometry.wcs.wcs.cdelt[0]) < 0  # RA decreasing along the columns
        info = {"theta": np.ascontiguousarray(np.pi / 2 - np.deg2rad(dec)),
                "nphi": np.full(ny, nx, dtype=np.uint64),
                "phi0": np.full(ny, np.deg2rad(ra[-1] if down else ra[0])),
                "ringstart": rows + np.uint64(nx - 1) if down else rows,
                "pixstride": -1 if down else 1}
        object.__setattr__(geometry, "_ring_info", info)
    return info


def _mstart(lmax: int) -> np.ndarray:
    m = np.arange(lmax + 1)
    return ((m * (2 * lmax + 1 - m)) // 2).astype(np.uint64)  # healpy order


def ring_adjoint(geometry, weighted: np.ndarray, lmax: int) -> np.ndarray:
    """Σ_i Y*_ℓm(n̂_i) x_i of a C-contiguous float64 map x (already weighted), ℓ ≤ ``lmax``."""
    import ducc0

    alm = np.zeros((1, almlib.nalm(lmax)), dtype=np.complex128)
    ducc0.sht.experimental.adjoint_synthesis(map=weighted.reshape(1, -1), alm=alm, lmax=lmax, mmax=lmax,
                                             mstart=_mstart(lmax), spin=0, nthreads=sht_threads(),
                                             **_rings(geometry))
    return alm[0]


def ring_synthesis(geometry, alm: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Σ a_ℓm Y_ℓm at the pixel centres written into ``out`` (C-contiguous float64)."""
    import ducc0

    lmax = geometry.lmax
    ducc0.sht.experimental.synthesis(alm=np.asarray(alm, dtype=np.complex128).reshape(1, -1),
                                     map=np.asarray(out).reshape(1, -1), lmax=lmax, mmax=lmax,
                                     mstart=_mstart(lmax), spin=0, nthreads=sht_threads(), **_rings(geometry))
    return out
