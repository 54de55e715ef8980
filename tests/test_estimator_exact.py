"""Normalisations, responses and N0 equal brute-force sums; grid independence; conventions."""

import numpy as np
import pytest
from spectra_helpers import cmb_like, flat_dl, white

from ksztri_infer.estimator import (
    KEstimator,
    LensingEstimator,
    SourceEstimator,
    harden_k,
)
from ksztri_infer.flatsky import Binner, FlatSkyGeometry, fourier_mask

LMIN, LMAX = 300.0, 700.0


def _tiny():
    # 18 x 20 pixels of 8': fundamental ~ 150, Nyquist ~ 1350
    return FlatSkyGeometry((18, 20), 8.0)


def _f(cl, lv):
    return np.interp(np.hypot(*lv), np.arange(cl.size), cl)


class Brute:
    """Direct double sums over the patch's mode lattice (no FFT, no grid wrap)."""

    def __init__(self, g, lmax):
        dly, dlx = g.fundamental
        kmax = int(np.ceil(2 * lmax / min(dly, dlx))) + 2
        ky, kx = np.meshgrid(np.arange(-kmax, kmax + 1), np.arange(-kmax, kmax + 1), indexing="ij")
        self.l = np.stack([ky.ravel() * dly, kx.ravel() * dlx])  # (2, n): (l_y, l_x)
        self.g = g

    def integral(self, L, func):
        """(1/A) Σ_l func(l, L − l) over all lattice l."""
        l1 = self.l
        l2 = np.asarray(L)[:, None] - l1
        return np.sum(func(l1, l2)) / self.g.area


def _rng_mask(lv, lmin=LMIN, lmax=LMAX):
    r = np.hypot(*lv)
    return (r >= lmin) & (r <= lmax)


def _lattice_L(g):
    dly, dlx = g.fundamental
    return [(0, 0), (0, 1), (1, 0), (2, -1), (-3, 2), (1, 4), (-4, -1)], (dly, dlx)


def _value_at(g, arr, ky, kx):
    """Half-plane array value at integer lattice point (ky, kx) (using h(-l) = h(l)*)."""
    if kx < 0 or (kx == 0 and ky < 0):
        ky, kx = -ky, -kx
    return arr[ky % g.shape[0], kx]


@pytest.mark.parametrize("legs_differ", [False, True])
def test_k_norm_equals_brute_force(legs_differ):
    g = _tiny()
    ctot_a = cmb_like() + white(30.0)
    ctot_b = cmb_like() + white(60.0) if legs_differ else None
    pk = flat_dl(3.0)
    est = KEstimator(g, pk, ctot_a, LMIN, LMAX, cl_tot_b=ctot_b, Lmax=2 * LMAX)
    cb = ctot_a if ctot_b is None else ctot_b
    bf = Brute(g, LMAX)

    def wa(lv):
        return _rng_mask(lv) * np.sqrt(_f(pk, lv)) / _f(ctot_a, lv)

    def wb(lv):
        return _rng_mask(lv) * np.sqrt(_f(pk, lv)) / _f(cb, lv)

    def u(lv):
        return np.sqrt(_f(pk, lv))

    Ls, (dly, dlx) = _lattice_L(g)
    norm = est.norm
    for ky, kx in Ls:
        L = np.array([ky * dly, kx * dlx])
        inv = bf.integral(L, lambda a, b: u(a) * u(b) * wa(a) * wb(b))
        assert _value_at(g, norm, ky, kx) == pytest.approx(1 / inv, rel=1e-8)
    # the 'filter' convention's integral ∫ W^A W^B
    c = est.convention_factor("filter")
    for ky, kx in Ls[1:4]:
        L = np.array([ky * dly, kx * dlx])
        f = bf.integral(L, lambda a, b: wa(a) * wb(b))
        n = _value_at(g, norm, ky, kx)
        assert _value_at(g, c, ky, kx) == pytest.approx(1 / (n * f), rel=1e-8)


@pytest.mark.parametrize("legs_differ", [False, True])
def test_lensing_source_responses_equal_brute_force(legs_differ):
    g = _tiny()
    cg = cmb_like()
    ca = cmb_like() + white(30.0)
    cb = cmb_like() + white(50.0) if legs_differ else ca
    pk = flat_dl(3.0)
    kw = dict(cl_tot_b=cb if legs_differ else None, Lmax=2 * LMAX)
    k = KEstimator(g, pk, ca, LMIN, LMAX, **kw)
    phi = LensingEstimator(g, cg, ca, LMIN, LMAX, **kw)
    src = SourceEstimator(g, ca, LMIN, LMAX, **kw)
    bf = Brute(g, LMAX)

    def inv_a(lv):
        return _rng_mask(lv) / _f(ca, lv)

    def inv_b(lv):
        return _rng_mask(lv) / _f(cb, lv)

    def fphi(L):
        def f(a, b):
            return _f(cg, a) * (L @ a) + _f(cg, b) * (L @ b)

        return f

    def u(lv):
        return np.sqrt(_f(pk, lv))

    def gsrc(a, b):
        return inv_a(a) * inv_b(b) / 2

    def gk(a, b):
        return u(a) * u(b) * inv_a(a) * inv_b(b)

    def fk(a, b):
        return u(a) * u(b)

    def one(a, b):
        return np.ones(a.shape[1])

    Ls, (dly, dlx) = _lattice_L(g)
    for ky, kx in Ls[1:]:
        L = np.array([ky * dly, kx * dlx])
        fp = fphi(L)
        gphi = lambda a, b, fp=fp: fp(a, b) * inv_a(a) * inv_b(b) / 2  # noqa: E731
        # normalisations
        n_phi = 1 / bf.integral(L, lambda a, b, gp=gphi, fp=fp: gp(a, b) * fp(a, b))
        n_src = 1 / bf.integral(L, lambda a, b: gsrc(a, b))
        n_k = 1 / bf.integral(L, lambda a, b: gk(a, b) * fk(a, b))
        assert _value_at(g, phi.norm, ky, kx) == pytest.approx(n_phi, rel=1e-8)
        assert _value_at(g, src.norm, ky, kx) == pytest.approx(n_src, rel=1e-8)
        # cross responses N^x ∫ g^x f^y
        pairs = [
            (k, phi, n_k * bf.integral(L, lambda a, b, fp=fp: gk(a, b) * fp(a, b))),
            (phi, k, n_phi * bf.integral(L, lambda a, b, gp=gphi: gp(a, b) * fk(a, b))),
            (k, src, n_k * bf.integral(L, lambda a, b: gk(a, b) * one(a, b))),
            (src, phi, n_src * bf.integral(L, lambda a, b, fp=fp: gsrc(a, b) * fp(a, b))),
        ]
        for x, y, expect in pairs:
            got = _value_at(g, x.response(y), ky, kx)
            assert got == pytest.approx(expect, rel=1e-8, abs=1e-14 * abs(expect) + 1e-300)


def test_hu_okamoto_identity_for_identical_legs():
    """For identical legs g^φ = f^φ/(2CC), so N^φ = 1/R^{φφ} = [∫ f²/(2CC)]^{-1}."""
    g = _tiny()
    cg = cmb_like()
    ca = cmb_like() + white(30.0)
    phi = LensingEstimator(g, cg, ca, LMIN, LMAX, Lmax=2 * LMAX)
    bf = Brute(g, LMAX)
    Ls, (dly, dlx) = _lattice_L(g)
    for ky, kx in Ls[1:]:
        L = np.array([ky * dly, kx * dlx])

        def r(a, b, L=L):
            f = _f(cg, a) * (L @ a) + _f(cg, b) * (L @ b)
            return _rng_mask(a) * _rng_mask(b) * f**2 / (2 * _f(ca, a) * _f(ca, b))

        assert _value_at(g, phi.norm, ky, kx) == pytest.approx(1 / bf.integral(L, r), rel=1e-8)


def test_n0_equals_brute_force_abcd():
    g = _tiny()
    pk = flat_dl(3.0)
    cs = cmb_like()
    na, nb, nc, nd = (white(s) for s in (20.0, 35.0, 50.0, 28.0))
    ca, cb, cc, cd = cs + na, cs + nb, cs + nc, cs + nd
    kab = KEstimator(g, pk, ca, LMIN, LMAX, cl_tot_b=cb, Lmax=2 * LMAX)
    kcd = KEstimator(g, pk, cc, LMIN, LMAX, cl_tot_b=cd, Lmax=2 * LMAX)
    # true spectra: shared signal cs, independent noise, plus extra correlated piece in A,C
    corr = 0.3 * white(20.0)
    s_ac, s_bd, s_ad, s_bc = cs + corr, cs, cs, cs
    n0 = kab.n0(kcd, cl_ac=s_ac, cl_bd=s_bd, cl_ad=s_ad, cl_bc=s_bc)
    bf = Brute(g, LMAX)

    def w(ct):
        return lambda lv: _rng_mask(lv) * np.sqrt(_f(pk, lv)) / _f(ct, lv)

    wa, wb, wc, wd = w(ca), w(cb), w(cc), w(cd)
    Ls, (dly, dlx) = _lattice_L(g)
    for ky, kx in Ls[1:]:
        L = np.array([ky * dly, kx * dlx])
        val = bf.integral(
            L,
            lambda a, b: wa(a) * wb(b)
            * (wc(a) * wd(b) * _f(s_ac, a) * _f(s_bd, b) + wc(b) * wd(a) * _f(s_ad, a) * _f(s_bc, b)),
        )
        expect = _value_at(g, kab.norm, ky, kx) * _value_at(g, kcd.norm, ky, kx) * val
        assert _value_at(g, n0, ky, kx) == pytest.approx(expect, rel=1e-8)
    with pytest.raises(ValueError, match="cl_ad"):
        kab.n0(kcd)


def test_n0_is_twice_norm_for_identical_legs(geom256):
    est = KEstimator(geom256, flat_dl(3.0), cmb_like() + white(15.0), 1000, 3000, Lmax=1500)
    n = est.norm
    sel = n > 0
    np.testing.assert_allclose(est.n0()[sel], 2 * n[sel], rtol=1e-10)


def test_crop_is_exact(geom256):
    """Results on the cropped alias-free grid equal those on the full grid for L ≤ Lmax."""
    kw = dict(cl_pksz=flat_dl(3.0), cl_tot=cmb_like() + white(15.0), lmin=1000, lmax=3000, Lmax=1200)
    a = KEstimator(geom256, **kw)
    b = KEstimator(geom256, crop=False, **kw)
    assert a.work.shape[0] < b.work.shape[0] == 256
    np.testing.assert_allclose(a.norm, b.norm, rtol=1e-9, atol=0)
    rng = np.random.default_rng(3)
    t = geom256.map2harm(rng.standard_normal(geom256.shape))
    ka, kb = a.reconstruct(t), b.reconstruct(t)
    np.testing.assert_allclose(ka, kb, rtol=1e-8, atol=1e-10 * np.abs(kb).max())


def _binned(g, arr, edges):
    return Binner(g, edges).bin(arr)


def test_norm_and_n0_independent_of_pixel_and_patch_size():
    """Same physical spectra on two pixel sizes and two patch sizes: same N_L within 1%.

    Bins hold many modes (8.5 and 12.8 deg patches); N^φ is compared as L⁴ N^φ, which is
    smooth across a bin (N^φ itself falls as L^-4 at low L).
    """
    spectra = dict(cl_pksz=flat_dl(3.0), cl_tot=cmb_like() + white(15.0), lmin=1500, lmax=3000)
    # L ≤ 1300: above, N^φ steepens so fast towards L ~ lmin that a bin average depends
    # on where the lattice puts its modes
    edges = np.linspace(100, 1300, 7)
    base = FlatSkyGeometry((256, 256), 2.0)
    finer = FlatSkyGeometry((384, 384), 4.0 / 3.0)  # same patch, smaller pixels
    bigger = FlatSkyGeometry((384, 384), 2.0)  # 1.5x the side
    vals = {}
    for name, g in (("base", base), ("finer", finer), ("bigger", bigger)):
        k = KEstimator(g, Lmax=1500, crop=False, **spectra)
        lens = LensingEstimator(g, cmb_like(), spectra["cl_tot"], 1500, 3000, Lmax=1500, crop=False)
        hk = harden_k(k, ["lensing"], cl_grad=cmb_like())
        vals[name] = [
            _binned(g, k.norm, edges),
            _binned(g, k.n0(), edges),
            _binned(g, g.lmap**4 * lens.norm, edges),
            _binned(g, hk.n0(), edges),
        ]
    assert finer.res_arcmin != base.res_arcmin
    for name in ("finer", "bigger"):
        for a, b in zip(vals[name], vals["base"]):
            np.testing.assert_allclose(a, b, rtol=0.01)


def test_conventions():
    g = FlatSkyGeometry((256, 256), 2.0)
    pk, ct = flat_dl(3.0), cmb_like() + white(15.0)
    k = KEstimator(g, pk, ct, 1000, 2500, Lmax=800)
    sel = (g.lmap > 0) & (g.lmap < 100)
    # 'filter' at L → 0: 1/(N ∫ W_l W_{L-l}) ≈ ∫ u² W² / ∫ W² (both squeezed-limit 1D integrals)
    ell = np.arange(1000, 2501, dtype=float)
    w = np.sqrt(pk[1000:2501]) / ct[1000:2501]
    expect = np.trapezoid(ell * pk[1000:2501] * w**2, ell) / np.trapezoid(ell * w**2, ell)
    got = k.convention_factor("filter")[sel]
    np.testing.assert_allclose(got, expect, rtol=0.03)
    # r24: c = 1/(N Fbar), Fbar = ∫ W² dl/l with unit beam and F
    fbar = np.trapezoid(w**2 / ell, ell)
    np.testing.assert_allclose(k.convention_factor("r24_act")[sel], 1 / (k.norm[sel] * fbar), rtol=1e-10)
    beam = np.full(3000, 0.5)
    np.testing.assert_allclose(
        k.convention_factor("r24_act", beam=beam)[sel], 4 / (k.norm[sel] * fbar), rtol=1e-10
    )
    assert np.all(k.convention_factor("unit")[sel] == 1)
    with pytest.raises(ValueError, match="convention"):
        k.convention_factor("bogus")


def test_fourier_mask_enters_filters():
    g = FlatSkyGeometry((128, 128), 2.0)
    fm = fourier_mask(g, 300, 200)
    k = KEstimator(g, flat_dl(3.0), cmb_like() + white(15.0), 1000, 2500, Lmax=800, fourier_mask=fm)
    wa = k.filter_a
    assert np.all(wa[~fm] == 0)
    assert np.all(wa[fm & (g.lmap > 1000) & (g.lmap < 2500)] > 0)
    k0 = KEstimator(g, flat_dl(3.0), cmb_like() + white(15.0), 1000, 2500, Lmax=800)
    sel = (g.lmap > 0) & (g.lmap < 800)
    # fewer modes -> larger normalisation
    assert np.all(k.norm[sel] > k0.norm[sel])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(lmin=3000, lmax=3000), "lmin must be < lmax"),
        (dict(lmin=3500, lmax=3000), "lmin must be < lmax"),
        (dict(cl_tot=np.ones(2000)), "cl_tot has 2000 multipoles"),
        (dict(cl_pksz=np.ones(2000)), "cl_pksz has 2000 multipoles"),
        (dict(cl_tot_b=np.ones(2500)), "cl_tot_b has 2500"),
        (dict(cl_tot=np.r_[np.ones(2000), np.zeros(3000)]), "cl_tot must be > 0"),
        (dict(cl_tot=np.r_[np.ones(2200), -np.ones(2800)]), "cl_tot must be > 0"),
        (dict(cl_tot=np.r_[np.ones(2200), np.nan, np.ones(2800)]), "cl_tot contains NaN"),
        (dict(lmax=12000), "Nyquist"),
        (dict(Lmax=-5), "Lmax"),
        (dict(fourier_mask=np.ones((3, 3), bool)), "fourier_mask has shape"),
    ],
)
def test_bad_input_names_the_argument(kwargs, match):
    g = FlatSkyGeometry((64, 64), 2.0)
    args = dict(geometry=g, cl_pksz=np.ones(5000), cl_tot=np.ones(5000), lmin=1000, lmax=3000)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        KEstimator(**args)


def test_bad_maps_rejected():
    g = FlatSkyGeometry((64, 64), 2.0)
    k = KEstimator(g, np.ones(5000), np.ones(5000), 1000, 3000)
    with pytest.raises(ValueError, match="ta has shape"):
        k.reconstruct(np.zeros((64, 64)))
    t = np.zeros(g.hshape, complex)
    t[1, 1] = np.inf
    with pytest.raises(ValueError, match="ta contains NaN or inf"):
        k.reconstruct(t)
    with pytest.raises(ValueError, match="tb has shape"):
        k.reconstruct(np.zeros(g.hshape, complex), np.zeros((3, 3)))
