"""kSZ models and the Limber C_L^KK: unit response, amplitude scaling, convergence, limits."""

import numpy as np
import pytest
from astropy import constants as const
from astropy import units as u
from scipy.integrate import quad

from ksztri_infer.theory.clkk import KFilter, clkk_limber, dk_dz
from ksztri_infer.theory.cosmology import C_KM_S, default_cosmology
from ksztri_infer.theory.filters import act_dr6_like_cltot
from ksztri_infer.theory.peta import default_p_eta
from ksztri_infer.theory.pksz import (
    LateKSZ,
    SPTPatchyKSZ,
    VisibilityPatchyKSZ,
    battaglia_d3000,
    dl_to_cl,
)
from ksztri_infer.theory.reionization import TanhHistory, optical_depth

LMIN, LMAX = 3000, 4000


@pytest.fixture(scope="module")
def filt():
    ell = np.arange(LMAX + 1, dtype=float)
    cl_ksz = dl_to_cl(ell, 2.0 * np.ones_like(ell))
    tot = act_dr6_like_cltot(LMAX, cl_ksz=cl_ksz)
    return KFilter(np.sqrt(cl_ksz), tot, LMIN, LMAX)


class _Separable:
    """dC_l/dz = u_l² p(z) with p a Gaussian, through the general (matrix) path."""

    def __init__(self, u, z0=8.0, s=1.0):
        self.u, self.z0, self.s = u, z0, s

    def p(self, z):
        return np.exp(-0.5 * ((z - self.z0) / self.s) ** 2) / (np.sqrt(2 * np.pi) * self.s)

    def z_support(self):
        return self.z0 - 8 * self.s, self.z0 + 8 * self.s

    def dcl_dz(self, ell, z):
        return self.p(np.asarray(z))[:, None] * np.interp(ell, np.arange(self.u.size),
                                                          self.u**2)[None, :]

    def cl(self, ell):
        return np.interp(ell, np.arange(self.u.size), self.u**2)


def test_unit_response_dk_dz_equals_p(filt):
    m = _Separable(filt.u)
    z = np.linspace(4, 12, 33)
    assert np.allclose(dk_dz(m, filt, z), m.p(z), rtol=1e-12)
    # the separable SPT path: with the filter's own u (flat D_ℓ = 2 μK²), dK/dz = kernel
    spt = SPTPatchyKSZ(TanhHistory(8.0, 3.0), d3000=2.0)
    assert np.allclose(dk_dz(spt, filt, z), spt.kernel(z), rtol=1e-12)


def test_clkk_scales_as_amplitude_squared(filt):
    h = TanhHistory(9.0, 3.0)
    L = np.array([30.0, 200.0, 800.0])
    a = clkk_limber(L, SPTPatchyKSZ(h, d3000=1.0), filt)
    b = clkk_limber(L, SPTPatchyKSZ(h, d3000=3.0), filt)
    assert np.allclose(b / a, 9.0, rtol=1e-12)
    v1 = clkk_limber(L, VisibilityPatchyKSZ(h, b=1.0), filt)
    v2 = clkk_limber(L, VisibilityPatchyKSZ(h, b=2.5), filt)
    assert np.allclose(v2 / v1, 2.5**2, rtol=1e-10)
    # a normalisation N_0^{-1} twice as large quarters C^KK
    f2 = KFilter(filt.u, filt.cl_tot, LMIN, LMAX, n0_inv=2 * filt.n0_inv)
    assert np.allclose(clkk_limber(L, SPTPatchyKSZ(h), f2) /
                       clkk_limber(L, SPTPatchyKSZ(h), filt), 0.25)


def test_limber_z_integral_converged_and_vs_quad(filt):
    h = TanhHistory(10.0, 4.0)
    L = np.array([20.0, 100.0, 500.0, 1000.0])
    for m in (SPTPatchyKSZ(h), VisibilityPatchyKSZ(h), LateKSZ()):
        a = clkk_limber(L, m, filt, n_z=160)
        b = clkk_limber(L, m, filt, n_z=640)
        assert np.allclose(a, b, rtol=1e-4)
    # independent adaptive quadrature of the same integrand
    c, pe, m = default_cosmology(), default_p_eta(), SPTPatchyKSZ(h)

    def integrand(z, Lv):
        dk = dk_dz(m, filt, np.array([z]))[0]
        chi = float(c.chi(z))
        return float(c.H(z)) / C_KM_S / chi**2 * dk**2 * float(pe(Lv / chi))

    lo, hi = m.z_support()
    ref = [quad(integrand, lo, hi, args=(Lv,), epsabs=0, epsrel=1e-9, limit=200)[0] for Lv in L]
    assert np.allclose(clkk_limber(L, m, filt), ref, rtol=1e-5)


def test_narrow_kernel_limit(filt):
    # p(z) → Gaussian of width s ≪ 1: C_L → H/(c χ²) P_η(L/χ) ∫ p² dz = ... /(2√π s)
    c, pe = default_cosmology(), default_p_eta()
    z0, s = 7.0, 0.01
    m = _Separable(filt.u, z0=z0, s=s)
    L = np.array([50.0, 300.0])
    chi = float(c.chi(z0))
    expect = float(c.H(z0)) / C_KM_S / chi**2 * pe(L / chi) / (2 * np.sqrt(np.pi) * s)
    assert np.allclose(clkk_limber(L, m, filt), expect, rtol=2e-3)


def test_polar_convolution_vs_annulus_overlap(filt):
    # ∫ d²l/(2π)² 1_A(l) 1_A(L−l) = area(A ∩ (A + L))/(2π)² for the annulus A
    def lens(r1, r2, d):
        if d >= r1 + r2:
            return 0.0
        if d <= abs(r1 - r2):
            return np.pi * min(r1, r2) ** 2
        a = r1**2 * np.arccos((d**2 + r1**2 - r2**2) / (2 * d * r1))
        b = r2**2 * np.arccos((d**2 + r2**2 - r1**2) / (2 * d * r2))
        cc = 0.5 * np.sqrt((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2))
        return a + b - cc

    R, r = LMAX + 0.5, LMIN - 0.5
    one = np.zeros(LMAX + 1)
    one[LMIN:] = 1.0
    for L in (10.0, 300.0, 1500.0):
        area = lens(R, R, L) - 2 * lens(R, r, L) + lens(r, r, L)
        got = filt.conv(one, one, L, n_phi=512)[0]
        assert got == pytest.approx(area / (2 * np.pi) ** 2, rel=5e-3)
    # the finite-L normalisation tends to the 1D N_0^{-1}
    assert filt.n_inv([1.0])[0] == pytest.approx(filt.n0_inv, rel=3e-3)


def test_conventions(filt):
    w2 = np.sum(filt._wl * filt.W**2)
    assert filt.convention_factor("unit", [10.0, 20.0]).tolist() == [1.0, 1.0]
    assert filt.convention_factor("filter", [10.0])[0] == pytest.approx((filt.n0_inv / w2) ** 2)
    ex = filt.convention_factor("filter", [5.0], exact=True)[0]
    assert ex == pytest.approx((filt.n0_inv / w2) ** 2, rel=2e-2)
    ell = filt.ell
    fbar = np.trapezoid(filt.W**2, np.log(ell))
    assert filt.convention_factor("r24_act")[0] == pytest.approx((filt.n0_inv / fbar) ** 2, rel=1e-4)
    # old files' names are read as the new ones
    assert filt.convention_factor("r24")[0] == filt.convention_factor("r24_act")[0]
    assert filt.convention_factor("ksztri")[0] == 1.0
    with pytest.raises(ValueError, match="convention"):
        filt.convention_factor("bogus")


def test_r24_spt_equals_filter_for_unit_beam_and_weight(filt):
    # F̄ = ∫ d²l/(2π)² W² B² F: with B = F = 1 it is the L → 0 filter normalisation
    spt = filt.convention_factor("r24_spt", [1.0, 300.0])
    assert np.allclose(spt, filt.convention_factor("filter", [1.0, 300.0]), rtol=1e-12)
    ex = filt.convention_factor("filter", [2.0], exact=True)[0]
    assert filt.convention_factor("r24_spt", [2.0], exact=True)[0] == pytest.approx(ex, rel=5e-3)
    # a beam and an ℓ weight enter F̄ squared and linearly; r24_act and r24_spt differ by
    # the measure (ℓ²/2π), ~10¹² for this filter's normalisation
    b = np.full(LMAX + 1, 0.5)
    fb = KFilter(filt.u, filt.cl_tot, LMIN, LMAX, beam=b, f_weight=np.full(LMAX + 1, 2.0))
    assert fb.convention_factor("r24_spt")[0] == pytest.approx(4 * spt[0], rel=1e-12)
    ratio = filt.convention_factor("r24_act")[0] / spt[0]
    assert 1e10 < ratio < 1e14


def test_spt_model_convention_and_kernel():
    # Battaglia+13/SPT use Δz = z_25 − z_75: Δz_10-90 = 2.1 ↔ 1.05, the formula's pivot
    m = SPTPatchyKSZ(TanhHistory(10.0, 2.1))
    assert m.d3000() == pytest.approx(2.03 * (11 / 11 - 0.12), rel=1e-6)
    assert battaglia_d3000(7.0, 2.1) == pytest.approx(2.03 * (8 / 11 - 0.12) * 2**0.51)
    z = np.linspace(*m.z_support(), 20001)
    k = m.kernel(z)
    assert np.trapezoid(k, z) == pytest.approx(1.0, rel=1e-6)
    cdf = np.cumsum(k) * (z[1] - z[0])
    z10, z90 = np.interp(0.9, cdf, z), np.interp(0.1, cdf, z)
    assert z10 - z90 == pytest.approx(2.1, rel=1e-3)


def test_visibility_model_brute_force_units():
    """dC/dz at one (ℓ, z) from astropy quantities with units, vs the model."""
    c = default_cosmology()
    h = TanhHistory(8.0, 3.0)
    m = VisibilityPatchyKSZ(h, bubble_radius=4.0)
    z, ell = 8.3, 3000.0
    ac = c.astropy
    n_h = (ac.Ob0 * ac.critical_density0 * (1 - c.y_he) / (const.m_p + const.m_e)).to(u.Mpc**-3)
    ne0 = n_h * (1 + c.f_he)
    chi = ac.comoving_distance(z).to(u.Mpc)
    x = float(h.xe(z))
    R = 4.0 * u.Mpc
    y = float(ell * R / chi)
    W = 3 * (np.sin(y) - y * np.cos(y)) / y**3
    tau = optical_depth(h, z)
    sv2 = c.sigma_vr2(z) * (u.km / u.s) ** 2
    dchidz = const.c / ac.H(z)
    val = (ac.Tcmb0.to(u.uK)) ** 2 * (const.sigma_T * ne0) ** 2 * dchidz * (1 + z) ** 4 \
        * np.exp(-2 * tau) / chi**2 * (sv2 / const.c**2) * x * (1 - x) \
        * (4 * np.pi / 3) * R**3 * W**2
    val = val.to(u.uK**2).value
    assert m.dcl_dz(np.array([ell]), np.array([z]))[0, 0] == pytest.approx(val, rel=1e-4)


def test_late_and_physics_trends(filt):
    late = LateKSZ(d3000=2.0, alpha=-0.3)
    assert late.d3000() == pytest.approx(2.0, rel=1e-3)
    ell = np.array([2000.0, 6000.0])
    dl = late.cl(ell) * ell * (ell + 1) / (2 * np.pi)
    assert dl[1] / dl[0] == pytest.approx(3.0**-0.3, rel=1e-3)
    lo, hi = late.z_support()
    assert hi <= 6.0
    # earlier or longer reionization raises both D_3000 and C^KK (both models)
    L = np.array([100.0])
    for cls in (SPTPatchyKSZ, VisibilityPatchyKSZ):
        base = cls(TanhHistory(8.0, 2.0))
        early = cls(TanhHistory(9.0, 2.0))
        longer = cls(TanhHistory(8.0, 3.0))
        cb = clkk_limber(L, base, filt)
        assert early.d3000() > base.d3000() and longer.d3000() > base.d3000()
        assert clkk_limber(L, early, filt) > cb and clkk_limber(L, longer, filt) > cb


def test_bad_filter_inputs():
    u_ = np.ones(5001)
    with pytest.raises(ValueError, match="cl_tot"):
        KFilter(u_, np.zeros(5001), 3000, 4000)
    with pytest.raises(ValueError, match="lmin"):
        KFilter(u_, np.ones(5001), 4000, 3000)
    with pytest.raises(ValueError, match="u has"):
        KFilter(np.ones(100), np.ones(5001), 3000, 4000)
    with pytest.raises(ValueError, match="n0_inv"):
        KFilter(u_, np.ones(5001), 3000, 4000, n0_inv=-1.0)
