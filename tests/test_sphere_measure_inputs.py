"""``ksztri measure``'s readers on CAR ILC outputs (docs/sphere.md, "Measurement inputs on
CAR"): the backend from the FITS card KSZBACK, the injected τ level on the sphere and the
refusal of the Fourier-mode mask on CAR inputs.

Independent routes: the flat reading against ``flatsky.io`` itself (bit-identical
geometry and data); the CAR geometry against ``CarGeometry`` built by hand (``same_grid``);
the τ level against a brute-force Σ_ℓ (2ℓ+1)/4π C_ℓ and against the pixel-area-weighted
mean of τ² of a full-sky CAR τ map drawn from the injected C^ττ.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ksztri_infer.config import ConfigError
from ksztri_infer.flatsky import FlatSkyGeometry
from ksztri_infer.flatsky import io as flat_io
from ksztri_infer.measure import map_reader
from ksztri_infer.measure.inputs import read_leg_data
from ksztri_infer.measure.noise_library import NoiseLibrary
from ksztri_infer.measure.preparation import flat_tautau, prepare
from ksztri_infer.readers import InputError

pytest.importorskip("pixell")

LMAX, LMAX_L, BAND = 100, 100.0, 10.0  # need = 150 + 10 ≤ N − 1 = 179 at 60′


def _car(res=60.0, **kw):
    from ksztri_infer.sphere import CarGeometry

    return CarGeometry.from_footprint(res, **kw)


def _write(path, g, card, data):
    from astropy.io import fits

    h = g.wcs.to_header()
    h["NAXIS"], h["NAXIS1"], h["NAXIS2"] = 2, g.shape[1], g.shape[0]
    if card is not None:
        h["KSZBACK"] = card
    path.parent.mkdir(parents=True, exist_ok=True)
    fits.PrimaryHDU(np.asarray(data, dtype=np.float64), header=h).writeto(path)


def _ilc_dir(root, g, card, n_splits=2):
    """``ILC/mv/ilc_split<k>.fits``, ``ilc_spectra.npz`` and a tapered mask, as ``ksztri ilc``
    writes them (white maps: power at every ℓ)."""
    rng = np.random.default_rng(3)
    for k in range(n_splits):
        _write(root / "ILC" / "mv" / f"ilc_split{k}.fits", g, card, rng.normal(size=g.shape))
    np.savez(root / "ILC" / "ilc_spectra.npz", cl_tot_mv=np.ones(400))
    y = np.linspace(0, np.pi, g.shape[0])[:, None] * np.ones(g.shape[1])
    _write(root / "mask.fits", g, card, 0.5 + 0.5 * np.sin(y))
    return root / "ILC", root / "mask.fits"


@pytest.fixture(scope="module")
def band():
    return _car(dec_range_deg=[-20, 20], ra_range_deg=[340, 20])


def test_car_ilc_outputs_read_as_car(tmp_path, band):
    ilc, mask = _ilc_dir(tmp_path, band, "car")
    data = read_leg_data(ilc, ["mv"], mask, LMAX, LMAX_L, BAND, n_splits=2)
    assert type(data.native).__name__ == "CarGeometry" and data.native.same_grid(band)
    assert data.native.lmax == 160  # lmax + L_max/2 + band (≤ N − 1 = 179; docs/sphere.md, the lmax rule)
    assert type(data.geometry).__name__ == "CarGeometry" and data.geometry.lmax == 160
    assert data.geometry.shape[0] < band.shape[0]  # the coarsest grid exact to ℓ = 160
    # the native alms at 160 are the N − 1 alms cropped (same quadrature, same pixels)
    full_g, m = map_reader.read_map(ilc / "mv" / "ilc_split0.fits")
    assert full_g.lmax == 179
    h = full_g.transfer_harm(full_g.map2harm(m), data.native)
    assert np.allclose(data.native.map2harm(m), h, rtol=0, atol=1e-10 * np.abs(h).max())
    assert data.splits["mv"][0].shape == data.geometry.hshape and data.n_splits == 2
    assert 0.0 <= data.mask.min() and data.mask.max() <= 1.0
    # forcing the flat backend on the same files reads them as today's flat patch
    flat = read_leg_data(ilc, ["mv"], mask, LMAX, LMAX_L, BAND, n_splits=2, kind="flat")
    assert isinstance(flat.native, FlatSkyGeometry)


def test_without_card_the_flat_reader_exactly(tmp_path, band):
    ilc, mask = _ilc_dir(tmp_path, band, None)
    p = ilc / "mv" / "ilc_split1.fits"
    g_ref, d_ref = flat_io.read_map(p, what="ILC map")
    g, d = map_reader.read_map(p, what="ILC map")
    assert isinstance(g, FlatSkyGeometry) and g.grid_key == g_ref.grid_key
    assert np.array_equal(d, d_ref) and d.dtype == d_ref.dtype
    assert map_reader.read_geometry(p).grid_key == flat_io.read_geometry(p).grid_key
    data = read_leg_data(ilc, ["mv"], mask, LMAX, LMAX_L, BAND, n_splits=2)
    assert isinstance(data.native, FlatSkyGeometry) and data.native.grid_key == g_ref.grid_key


def test_unknown_card_names_the_file(tmp_path, band):
    ilc, mask = _ilc_dir(tmp_path, band, "car")
    bad = ilc / "mv" / "ilc_split1.fits"
    bad.unlink()
    _write(bad, band, "healpix", np.ones(band.shape))
    with pytest.raises(InputError, match=r"ilc_split1\.fits.*KSZBACK.*'healpix'"):
        read_leg_data(ilc, ["mv"], mask, LMAX, LMAX_L, BAND, n_splits=2)


def test_noise_library_checks_car_files(tmp_path, band):
    ilc, mask = _ilc_dir(tmp_path, band, "car")
    data = read_leg_data(ilc, ["mv"], mask, LMAX, LMAX_L, BAND, n_splits=2)
    tmpl = str(tmp_path / "noise" / "{variant}_{sim}_{split}.fits")
    for k in range(2):
        _write(tmp_path / "noise" / f"mv_0_{k}.fits", band, "car", np.full(band.shape, 1.0 + k))
    lib = NoiseLibrary(tmpl, data.native, data.geometry, ["mv"], 2)
    lib.check(1)
    assert lib.read(0, 1, "mv").shape == data.geometry.hshape
    other = _car(dec_range_deg=[-10, 30], ra_range_deg=[340, 20])  # another band, same shape
    (tmp_path / "noise" / "mv_0_1.fits").unlink()
    _write(tmp_path / "noise" / "mv_0_1.fits", other, "car", np.ones(other.shape))
    with pytest.raises(InputError, match=r"mv_0_1\.fits has geometry"):
        lib.check(1)


def _setup(geom, L_top, rms):
    cfg = SimpleNamespace(L_edges=[10.0, L_top], transfer=SimpleNamespace(max_tau_rms=rms))
    return SimpleNamespace(data=SimpleNamespace(geometry=geom), cfg=cfg)


def test_sphere_tau_level_gives_max_tau_rms():
    g = _car(60.0)  # full sky, ℓ ≤ 179
    rms, L_top = 0.2, 100.0
    cl, level = flat_tautau(_setup(g, L_top, rms))
    ell = np.arange(cl.size)
    assert np.isclose(np.sum((2 * ell + 1) / (4 * np.pi) * cl), rms**2, rtol=1e-12)  # brute force
    assert np.all(cl[1:151] == level) and cl[0] == 0 and not np.any(cl[151:])
    rng = np.random.default_rng(11)
    a = np.asarray(g.pixel_areas())
    ms = [float(np.sum(a * g.harm2map(g.gaussian_harm(cl[: g.lmax + 1], rng)) ** 2) / (4 * np.pi))
          for _ in range(3)]
    # relative scatter of one full-sky draw: sqrt(2/Σ(2ℓ+1)) ≈ 0.6%; 3 draws
    assert abs(np.mean(ms) / rms**2 - 1) < 0.02


def test_flat_tau_level_is_the_old_arithmetic():
    g = FlatSkyGeometry((64, 64), 2.0)
    cl, level = flat_tautau(_setup(g, 3000.0, 0.2))
    n_modes = float(np.sum(g.multiplicity[(g.lmap <= 4500.0) & (g.lmap > 0)]))
    assert level == 0.2**2 * g.area / n_modes  # bit-identical to the expression before the port


def test_fourier_mask_refused_on_car(tmp_path, band, capsys):
    import yaml

    from ksztri_infer.cli import main

    ilc, mask = _ilc_dir(tmp_path, band, "car", n_splits=4)
    cfg = {"lmin": 20, "lmax": LMAX, "L_edges": [20, 60, 100], "band": BAND,
           "filter": {"maps_masked": True}}
    with pytest.raises(ConfigError, match=r"config key fourier_mask\.enabled.*CAR"):
        prepare(ilc, mask, cfg)
    path = tmp_path / "measure.yaml"
    path.write_text(yaml.safe_dump(cfg))
    capsys.readouterr()
    rc = main(["measure", "--maps", str(ilc), "--mask", str(mask), "--out", str(tmp_path / "o"),
               "--config", str(path), "--quiet", "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "fourier_mask.enabled" in err[0], err
    assert not (tmp_path / "o" / "measurement.json").exists()
