"""Non-Limber C^KK: the anisotropic P_η against a 3D integral, the fast ratio against the
flat-sky double integral, and the Limber limit."""

import numpy as np
import pytest

from ksztri_infer.theory.clkk import KFilter, clkk, clkk_flat_sky_direct
from ksztri_infer.theory.filters import act_dr6_like_cltot
from ksztri_infer.theory.peta import p_eta_coefficients, p_eta_perp
from ksztri_infer.theory.pksz import SPTPatchyKSZ, dl_to_cl
from ksztri_infer.theory.reionization import TanhHistory

LMIN, LMAX = 3000, 4000


@pytest.fixture(scope="module")
def filt():
    ell = np.arange(LMAX + 1, dtype=float)
    cl_ksz = dl_to_cl(ell, 2.0 * np.ones_like(ell))
    return KFilter(np.sqrt(cl_ksz), act_dr6_like_cltot(LMAX, cl_ksz=cl_ksz), LMIN, LMAX)


def _pk_toy(q):
    q = np.asarray(q, dtype=float)
    return q**3 * np.exp(-((q / 0.05) ** 2))


@pytest.mark.parametrize("mu", [0.0, 0.6, 1.0])
def test_anisotropic_p_eta_vs_3d_integral(mu):
    """P_η(k, μ) = 2/σ⁴ ∫ d³q/(2π)³ P_vr(q) P_vr(k − q) by brute force in spherical q."""
    k = 0.04
    c = p_eta_coefficients([k], _pk_toy, qmin=1e-5, qmax=0.5, n_outer=64, n_inner=48)[:, 0]
    fast = c[0] + c[1] * mu**2 + c[2] * mu**4
    q = np.linspace(1e-4, 0.25, 160)
    wq = np.gradient(q)
    x, wt = np.polynomial.legendre.leggauss(48)
    ph = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    Q, CT, PH = np.meshgrid(q, x, ph, indexing="ij")
    st = np.sqrt(1 - CT**2)
    qx, qy, qz = Q * st * np.cos(PH), Q * st * np.sin(PH), Q * CT
    px, py, pz = k * np.sqrt(1 - mu**2) - qx, -qy, k * mu - qz
    P = np.sqrt(px**2 + py**2 + pz**2)
    f = qz**2 / Q**4 * _pk_toy(Q) * pz**2 / P**4 * _pk_toy(P)
    integral = np.sum(f * Q**2 * wq[:, None, None] * wt[None, :, None]) * (2 * np.pi / 48)
    s2 = np.trapezoid(_pk_toy(q), q) / (6 * np.pi**2)
    brute = 2 * integral / (2 * np.pi) ** 3 / s2**2
    assert fast == pytest.approx(brute, rel=1e-3)
    if mu == 0.0:
        assert c[0] == pytest.approx(p_eta_perp([k], _pk_toy, qmin=1e-5, qmax=0.5, n_outer=64,
                                                n_inner=48)[0], rel=1e-12)


@pytest.mark.parametrize("dz", [0.5, 2.1])
def test_nonlimber_vs_flat_sky_double_integral(filt, dz):
    m = SPTPatchyKSZ(TanhHistory(10.0, dz))
    L = np.array([30.0, 85.0])
    fast = clkk(L, m, filt, limber=False)
    direct = clkk_flat_sky_direct(L, m, filt, n_z=64, n_k=1500)
    np.testing.assert_allclose(fast / direct, 1.0, rtol=0.01)
    lim = clkk(L, m, filt)
    ratio = fast / lim
    # short reionization: a large suppression at L = 30 (0.63 for dz = 0.5, 0.91 for 2.1)
    assert ratio[0] < ratio[1] < 1.0
    assert ratio[0] == pytest.approx({0.5: 0.633, 2.1: 0.915}[dz], abs=0.01)


def test_nonlimber_tends_to_limber(filt):
    # broad kernel or high L: the ratio → 1 (within 1 % above L ≈ 250 for dz ≥ 1)
    m = SPTPatchyKSZ(TanhHistory(10.0, 4.0))
    L = np.array([250.0, 600.0])
    assert np.allclose(clkk(L, m, filt, limber=False) / clkk(L, m, filt), 1.0, atol=0.01)


def test_anisotropic_coefficients_converged_and_isotropic_at_k0():
    from ksztri_infer.theory.cosmology import default_cosmology

    c = default_cosmology()

    def pk(q):
        return c.pk_lin(q, 0.0)

    k = np.array([1e-3, 0.03, 1.0])
    a = p_eta_coefficients(k, pk)
    b = p_eta_coefficients(k, pk, n_outer=320, n_inner=192)
    for mu in (0.5, 1.0):
        pa, pb = (x[0] + x[1] * mu**2 + x[2] * mu**4 for x in (a, b))
        np.testing.assert_allclose(pa, pb, rtol=1e-3)
    # at k → 0 the pair (q, −q) has no preferred direction: P_η becomes isotropic
    r = p_eta_coefficients([1e-6], pk, qmin=1e-8)[:, 0]
    assert abs(r[1] / r[0]) < 1e-3 and abs(r[2] / r[0]) < 1e-2
