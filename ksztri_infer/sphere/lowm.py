"""Low-band-limit analysis of a band footprint by a matrix DFT
(``docs/sphere.md``, "Curved measurement cost").

The K products of the measurement are projected on Y_LM only up to L_max (≈ 300) from
maps of the working grid (N ≥ 2 ℓmax + L_max + 1 rows). pixell's ``map2alm`` pads every
ring of a band footprint to the full circle (2N points) and FFTs it, to keep m ≤ L_max;
here the ring sums Σ_j T_ij e^{−i m φ_j} for m ≤ L come from one real matrix product of
the footprint's columns with cached cos/sin tables (cost ∝ n_rows · n_cols · L), then
ducc0's ``leg2alm`` does the Legendre sums: a_ℓm = Σ_i a_i λ_ℓm(θ_i) Σ_j T_ij e^{−imφ_j},
the same pixel-area-weighted projection as ``CarGeometry.map2harm`` (it is used where
it is the cheaper route: :func:`use_lowm`).
"""

from __future__ import annotations

import numpy as np

from . import footprint as fp
from .quadrature import sht_threads

__all__ = ["use_lowm", "lowm_map2alm"]

#: measured here (ducc0 r2c vs OpenBLAS dgemm, one thread): a matrix-DFT multiply-add costs
#: ≈ 0.3 of an FFT's n log₂ n step; the padding pixell does costs about as much as the FFT
_MAC_PER_FFT_STEP = 0.3


def use_lowm(geometry, lmax: int) -> bool:
    """Whether :func:`lowm_map2alm` is the cheaper route for a band footprint and ``lmax``:
    2 n_cols (lmax+1) multiply-adds per ring against ≈ 2 × 2N log₂ 2N of pixell's padded FFT."""
    if geometry.fullsky:
        return False
    nphi = 2 * geometry.nrows_fullsky
    mac = 2.0 * geometry.shape[1] * (int(lmax) + 1) * _MAC_PER_FFT_STEP
    return mac < 2.0 * nphi * np.log2(nphi)


def _tables(geometry, lmax: int):
    """(cos mφ_j, sin mφ_j) of shape (n_cols, lmax+1), θ of the rows, ducc's m tables; cached
    on the geometry per lmax."""
    cache = geometry.__dict__.setdefault("_lowm_tables", {})
    if lmax not in cache:
        dec, ra = fp.pixel_centres(geometry.shape, geometry.wcs)
        phase = np.deg2rad(ra)[:, None] * np.arange(lmax + 1)[None, :]
        theta = np.ascontiguousarray(np.pi / 2 - np.deg2rad(dec))
        m = np.arange(lmax + 1)
        mstart = (m * (2 * lmax + 1 - m)) // 2  # healpy order: index(ℓ, m) = mstart[m] + ℓ
        cache.clear()  # one band-limit at a time (the K's L_max)
        cache[lmax] = (np.cos(phase), np.sin(phase), theta, m.astype(np.uint64), mstart.astype(np.uint64))
    return cache[lmax]


def lowm_map2alm(geometry, m: np.ndarray, lmax: int) -> np.ndarray:
    """a_ℓm = Σ_i a_i Y*_ℓm(n̂_i) T_i for ℓ ≤ ``lmax`` (healpy order, complex128) of a map
    of the band footprint ``geometry`` (a_i the pixel areas): module doc."""
    import ducc0

    cos, sin, theta, mval, mstart = _tables(geometry, int(lmax))
    arr = np.asarray(m, dtype=np.float64)
    leg = np.empty((1, arr.shape[0], int(lmax) + 1), dtype=np.complex128)
    leg[0].real = arr @ cos
    leg[0].imag = arr @ sin
    leg[0].imag *= -1.0  # Σ_j T_j e^{−imφ_j}
    leg[0] *= geometry._row_areas()[:, None]
    return ducc0.sht.experimental.leg2alm(leg=leg, spin=0, lmax=int(lmax), mval=mval, mstart=mstart,
                                          theta=theta, nthreads=sht_threads())[0]
