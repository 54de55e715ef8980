"""The cost of the curved measurement (docs/sphere.md, "Curved measurement cost").

* The matrix-DFT low-band-limit analysis (``sphere.lowm``) against pixell's own
  ``curvedsky.map2alm`` with the pixel areas as ring weights (the route it replaces), on
  footprints with and without an RA wrap through 0°, and where it is (not) chosen.
* The SHT count of one RDN0 index is in tests/test_cli_bench.py (``--curved``).
* 2 MPI ranks of ``ksztri measure`` on a small CAR sky give the serial measurement.json
  numbers (slow; skipped without mpiexec/mpi4py).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pixell")


def _pixell_area_weighted(g, m, lmax):
    """Σ_i a_i Y*_ℓm T_i by pixell (cyl, ring weights = pixel areas in ducc's ring order)."""
    from pixell import curvedsky, enmap

    return curvedsky.map2alm(enmap.ndmap(np.asarray(m, float), g.wcs), lmax=lmax, spin=0, method="cyl",
                             weights=g._weights(), nthread=1)


@pytest.mark.parametrize("dec, ra", [((-12.0, 8.0), (-10.0, 10.0)), ((-40.0, -20.0), (340.0, 15.0))])
def test_lowm_analysis_equals_pixell(dec, ra):
    from ksztri_infer.sphere import CarGeometry
    from ksztri_infer.sphere.lowm import lowm_map2alm, use_lowm

    g = CarGeometry.from_footprint(30.0, dec, ra)  # 360 rows per π: a few dozen pixels a side
    m = np.random.default_rng(1).standard_normal(g.shape)
    lmax = 40
    ref = _pixell_area_weighted(g, m, lmax)
    got = lowm_map2alm(g, m, lmax)
    assert got.shape == ref.shape and got.dtype == np.complex128
    assert np.max(np.abs(got - ref)) < 1e-12 * np.max(np.abs(ref))
    assert use_lowm(g, lmax)
    # CarGeometry.map2harm takes this route and gives the same alms (the K products' call)
    h = g.map2harm(m.copy(), check=False, lmax=lmax, quadrature=True, overwrite=True)
    assert np.max(np.abs(h - ref)) < 1e-12 * np.max(np.abs(ref))


def test_lowm_is_not_chosen_where_the_fft_is_cheaper():
    from ksztri_infer.sphere import CarGeometry
    from ksztri_infer.sphere.lowm import use_lowm

    band = CarGeometry.from_footprint(30.0, (-30.0, 30.0), (0.0, 60.0))
    assert use_lowm(band, 30) and not use_lowm(band, band.lmax)  # the high-ℓ analyses stay pixell's
    assert not use_lowm(CarGeometry.from_footprint(30.0), 30)  # the full sky: pixell's exact 2d
    wide = CarGeometry.from_footprint(30.0, (-30.0, 30.0), None)  # all RA: the padded FFT costs nothing
    assert not use_lowm(wide, 200)
