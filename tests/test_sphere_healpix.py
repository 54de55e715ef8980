"""HEALPix input (``docs/sphere.md``, "HEALPix input"): a band-limited sky written by
healpy is read back, its alms recovered, and brought onto CAR as the backend's own
synthesis of the same alms; bad files are one InputError naming the file."""

from __future__ import annotations

import numpy as np
import pytest

from ksztri_infer.readers import InputError
from ksztri_infer.seeding import stream

healpy = pytest.importorskip("healpy")
sphere = pytest.importorskip("ksztri_infer.sphere.geometry")
from ksztri_infer.sphere.healpix import healpix_alm, healpix_to_car, read_healpix_map  # noqa: E402

NSIDE, LMAX = 64, 96


@pytest.fixture(scope="module")
def sky(tmp_path_factory):
    car = sphere.CarGeometry.from_footprint(60.0, lmax=LMAX)
    ell = np.arange(LMAX + 1.0)
    cl = 1.0 / (ell + 10.0) ** 2
    alm = car.gaussian_harm(cl, stream(0, "test", "healpix"))
    m = healpy.alm2map(alm, NSIDE, lmax=LMAX)
    path = tmp_path_factory.mktemp("hp") / "sky.fits"
    # stored in NESTED order: the reader must reorder it to RING
    healpy.write_map(str(path), healpy.reorder(m, r2n=True), nest=True, overwrite=True, dtype=np.float64)
    return car, alm, m, path


def test_read_reorders_nested_and_recovers_alms(sky):
    car, alm, m, path = sky
    got, nside = read_healpix_map(path)
    assert nside == NSIDE
    np.testing.assert_allclose(got, m, rtol=0, atol=1e-12 * np.abs(m).max())
    back = healpix_alm(got, LMAX, niter=3)
    assert np.max(np.abs(back - alm)) < 1e-4 * np.max(np.abs(alm))


def test_to_car_is_the_backend_synthesis_of_the_alms(sky):
    car, alm, m, _ = sky
    got = healpix_to_car(m, car)
    ref = np.asarray(car.harm2map(alm))
    assert np.max(np.abs(got - ref)) < 1e-4 * np.max(np.abs(ref))


def test_bad_files_name_the_file(tmp_path):
    missing = tmp_path / "none.fits"
    with pytest.raises(InputError, match="none.fits"):
        read_healpix_map(missing)
    junk = tmp_path / "junk.fits"
    junk.write_bytes(b"not a fits file")
    with pytest.raises(InputError, match="junk.fits"):
        read_healpix_map(junk)
