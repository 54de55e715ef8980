"""Reionization histories, duration conventions, optical depth; background cosmology."""

import numpy as np
import pytest
from scipy.optimize import brentq

from ksztri_infer.theory.cosmology import default_cosmology
from ksztri_infer.theory.reionization import TanhHistory, optical_depth


@pytest.mark.parametrize("a_z", [0.4, 1.0, 3.0, 8.0])
def test_quantiles_closed_form_vs_root_finding(a_z):
    h = TanhHistory(z_mid=8.0, dz=4.0, a_z=a_z)
    for p in (0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95):
        zr = brentq(lambda z, p=p: float(h.xe(z)) - p, 0.01, 60.0, xtol=1e-12)
        assert abs(float(h.z_at(p)) - zr) < 1e-8
    z10, zm, z90 = (float(h.z_at(p)) for p in (0.1, 0.5, 0.9))
    assert zm == pytest.approx(8.0)
    assert z10 - z90 == pytest.approx(4.0)
    assert (z10 - zm) / (zm - z90) == pytest.approx(a_z)


def test_symmetric_conversions():
    h = TanhHistory(z_mid=7.0, dz=3.0)
    assert h.duration("25-75") == pytest.approx(1.5)  # atanh 0.8 = 2 atanh 0.5
    assert h.duration("05-95") == pytest.approx(3.0 * np.arctanh(0.9) / np.arctanh(0.8))
    h2 = TanhHistory.from_duration(7.0, 1.5, "25-75")
    assert h2.dz == pytest.approx(3.0)
    h3 = TanhHistory.from_duration(8.0, 5.0, "05-95", a_z=2.0)
    assert h3.duration("05-95") == pytest.approx(5.0)


def test_derivative_and_monotonic():
    h = TanhHistory(z_mid=9.0, dz=5.0, a_z=2.5)
    z = np.linspace(4.5, 20, 400)
    x = h.xe(z)
    assert np.all(np.diff(x) <= 0) and x[0] > 0.99 and x[-1] < 0.02
    num = (h.xe(z + 1e-5) - h.xe(z - 1e-5)) / 2e-5
    assert np.allclose(h.dxe_dz(z), num, atol=1e-7)


def test_bad_histories():
    with pytest.raises(ValueError, match="dz"):
        TanhHistory(z_mid=8.0, dz=-1.0)
    with pytest.raises(ValueError, match="z_90"):
        TanhHistory(z_mid=3.0, dz=8.0)
    with pytest.raises(ValueError, match="convention"):
        TanhHistory(8.0, 2.0).duration("75-25")


def test_unvalidated_history_is_vectorised_and_allows_long_durations():
    """validate=False (the inference's built-ins): arrays of (z_mid, dz) give each history's
    quantile, and a history not 90 % ionized today still has an x_e and a τ."""
    z, dz = np.array([6.0, 8.0, 10.0]), np.array([1.0, 3.0, 5.5])
    zq = TanhHistory(z_mid=z, dz=dz, validate=False).z_at(0.99)
    np.testing.assert_array_equal(zq, [TanhHistory(z_mid=a, dz=b).z_at(0.99) for a, b in zip(z, dz)])
    h = TanhHistory(z_mid=3.0, dz=8.0, validate=False)
    assert 0.5 < float(h.xe(0.0)) < 0.9 and 0 < optical_depth(h) < 1
    assert h == TanhHistory(z_mid=3.0, dz=8.0, validate=False) and "validate" not in repr(h)


def test_optical_depth_matches_camb():
    """CAMB solves z_re for τ = 0.06 with its tanh-in-(1+z)^{3/2} history and helium model;
    our τ integral of that history (with helium) must return 0.06."""
    camb = pytest.importorskip("camb")
    c = default_cosmology()
    p = camb.CAMBparams()
    h = c.astropy.h
    p.set_cosmology(H0=c.astropy.H0.value, ombh2=c.astropy.Ob0 * h**2,
                    omch2=c.astropy.meta["Oc0"] * h**2, mnu=0.06, YHe=c.y_he,
                    TCMB=c.astropy.Tcmb0.value, tau=0.06)
    p.WantCls = False
    p.WantTransfer = False
    res = camb.get_background(p)
    zre = res.Params.Reion.redshift
    dzr = res.Params.Reion.delta_redshift

    class CambHistory:
        def xe(self, z):
            y, yre = (1 + z) ** 1.5, (1 + zre) ** 1.5
            return 0.5 * (1 + np.tanh((yre - y) / (1.5 * np.sqrt(1 + zre) * dzr)))

    assert optical_depth(CambHistory(), cosmo=c) == pytest.approx(0.06, rel=2e-3)


def test_optical_depth_scalings():
    c = default_cosmology()
    t_early = optical_depth(TanhHistory(10.0, 2.0), cosmo=c)
    t_late = optical_depth(TanhHistory(7.0, 2.0), cosmo=c)
    assert t_early > t_late
    # helium adds f_He of the hydrogen-only optical depth, plus He II below z ≈ 3.5
    h = TanhHistory(8.0, 2.0)
    t_h = optical_depth(h, cosmo=c, helium=False)
    ratio = optical_depth(h, cosmo=c) / t_h
    expect = 1 + c.f_he + c.f_he * optical_depth(h, 3.5, cosmo=c, helium=False) / t_h
    assert ratio == pytest.approx(expect, rel=3e-3)


def test_background_vs_astropy_and_growth():
    c = default_cosmology()
    z = np.array([0.1, 1.0, 6.0, 15.0])
    assert np.allclose(c.chi(z), c.astropy.comoving_distance(z).value, rtol=1e-6)
    assert np.allclose(c.H(z), c.astropy.H(z).value, rtol=1e-8)
    # f ≈ Ω_m(z)^0.55 (Linder) to ~1 %
    assert np.allclose(c.growth_rate(z), c.astropy.Om(z) ** 0.55, rtol=0.015)
    # σ8 of the shipped table
    k = np.geomspace(1e-5, 50, 20000)
    x = k * 8 / c.astropy.h
    w = 3 * (np.sin(x) - x * np.cos(x)) / x**3
    s8 = np.sqrt(np.trapezoid(c.pk_lin(k, 0.0) * w**2 * k**3, np.log(k)) / (2 * np.pi**2))
    assert s8 == pytest.approx(c.astropy.meta["sigma8"], rel=3e-3)
    with pytest.raises(ValueError, match="z ="):
        c.pk_lin(0.1, 45.0)
