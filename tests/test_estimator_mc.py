"""Monte Carlo checks: N0 from Gaussian sims, unit response to an injected modulation,
lensing-hardening, and the cross-split estimator's insensitivity to the noise level."""

import itertools

import numpy as np
import pytest
from spectra_helpers import cmb_like, flat_dl, white

from ksztri_infer.estimator import (
    KEstimator,
    LensingEstimator,
    SourceEstimator,
    SplitKSet,
    cross_split_power,
    cross_split_spectrum,
    harden_k,
)
from ksztri_infer.flatsky import Binner, FlatSkyGeometry, gaussian_harm, spectrum_to_grid

LMIN, LMAX = 1000.0, 2500.0


def _mean_and_err(samples):
    s = np.asarray(samples)
    return s.mean(axis=0), s.std(axis=0, ddof=1) / np.sqrt(len(s))


@pytest.fixture(scope="module")
def geom():
    return FlatSkyGeometry((192, 192), 2.0)  # 6.4 deg, Nyquist 5400


def test_mc_n0_equals_analytic_identical_and_different_legs(geom):
    rng = np.random.default_rng(7)
    sig = cmb_like() + flat_dl(3.0)
    na, nb = white(20.0), white(45.0)
    k_same = KEstimator(geom, flat_dl(3.0), sig + na, LMIN, LMAX, Lmax=1000)
    k_ab = KEstimator(geom, flat_dl(3.0), sig + na, LMIN, LMAX, cl_tot_b=sig + nb, Lmax=1000)
    edges = np.linspace(50, 1000, 6)
    b = Binner(geom, edges)
    same, ab = [], []
    for _ in range(60):
        s = gaussian_harm(geom, sig, rng)
        ta = s + gaussian_harm(geom, na, rng)
        tb = s + gaussian_harm(geom, nb, rng)
        same.append(b.spectrum(k_same.reconstruct(ta)))
        ab.append(b.spectrum(k_ab.reconstruct(ta, tb)))
    for samples, expect in (
        (same, b.bin(k_same.n0())),
        (ab, b.bin(k_ab.n0(cl_ac=sig + na, cl_bd=sig + nb, cl_ad=sig, cl_bc=sig))),
    ):
        mean, err = _mean_and_err(samples)
        # L = 0 bin excluded; the mean field of a periodic Gaussian sim is zero
        assert np.all(np.abs(mean - expect) < 4 * err), (mean / expect, err / expect)
        assert np.all(err / expect < 0.05)
    # N0 = 2N for identical legs with the true C^tot
    np.testing.assert_allclose(b.bin(k_same.n0()), 2 * b.bin(k_same.norm), rtol=1e-10)


def _modulated_ksz(geom, cl_pksz, cl_tau, rng):
    """T = g sqrt(1 + τ) (docs/simulator.md); returns harmonic T and τ."""
    g = geom.harm2map(gaussian_harm(geom, cl_pksz, rng))
    tau_h = gaussian_harm(geom, cl_tau, rng)
    tau = geom.harm2map(tau_h)
    assert tau.min() > -1
    return geom.map2harm(g * np.sqrt(1 + tau)), tau_h


def _tau_spectrum(amp=2e-5, lcut=150.0):
    """Large-scale modulation spectrum; rms τ ≈ 0.19 (so 1 + τ > 0 on the patch)."""
    ell = np.arange(20001.0)
    return amp * np.exp(-((ell / lcut) ** 2))


@pytest.fixture(scope="module")
def big():
    return FlatSkyGeometry((384, 384), 2.0)  # 12.8 deg: many modes at L < 240


@pytest.mark.parametrize("legs_differ", [False, True])
def test_unit_response_to_injected_modulation(big, legs_differ):
    geom = big
    rng = np.random.default_rng(11)
    pk = flat_dl(30.0)  # a strong kSZ-like signal, flat in D_ell
    ctt = _tau_spectrum()
    na = white(3.0)
    nb = white(6.0) if legs_differ else na
    est = KEstimator(geom, pk, pk + na, LMIN, LMAX, cl_tot_b=pk + nb if legs_differ else None,
                     Lmax=600)
    b = Binner(geom, [20, 120, 240])
    cross, auto = [], []
    for _ in range(12):
        t, tau = _modulated_ksz(geom, pk, ctt, rng)
        ta = t + gaussian_harm(geom, na, rng)
        tb = t + gaussian_harm(geom, nb, rng) if legs_differ else ta
        k = est.reconstruct(ta, tb)
        cross.append(b.spectrum(k, tau))
        auto.append(b.spectrum(tau))
    ratio = np.sum(cross, axis=0) / np.sum(auto, axis=0)
    np.testing.assert_allclose(ratio, 1.0, atol=0.05)


def _first_order_lensing(geom, t_h, phi_h):
    """δT = ∇φ·∇T̃ (harmonic), from FFT derivatives."""
    gx = lambda h: geom.harm2map(1j * geom.lxmap * h)  # noqa: E731
    gy = lambda h: geom.harm2map(1j * geom.lymap * h)  # noqa: E731
    return geom.map2harm(gx(phi_h) * gx(t_h) + gy(phi_h) * gy(t_h))


def _fixed_amplitude(geom, cl, rng):
    """A Gaussian-phase field with |T_l|² = A C_l exactly (no amplitude scatter)."""
    t = gaussian_harm(geom, cl, rng)
    amp = np.sqrt(geom.area * spectrum_to_grid(cl, geom.lmap))
    return np.where(np.abs(t) > 0, t / np.where(np.abs(t) > 0, np.abs(t), 1) * amp, 0)


def _linear_response(geom, est, t, perturb, idx):
    """Map-level response of ``est`` to a single real plane-wave field at mode ``idx``.

    ``perturb(t, field_h)`` returns the part of the map linear in the field. The
    field's mode is set to a and to i·a: the pairing T_l T_{-l} (the response) is the
    same in both, the pairing with T_{2L-l} flips sign and cancels in the average; with a
    fixed-amplitude T the remaining sum over |T_l|² is its ensemble mean, so the result
    is the ensemble response, with no Monte Carlo noise.
    """
    acc = 0.0
    for amp in (1.0, 1j):
        field = np.zeros(geom.hshape, complex)
        field[idx] = amp * geom.area
        dt = perturb(t, field)
        k = est.reconstruct(t, dt) + est.reconstruct(dt, t)
        acc = acc + 0.5 * k[idx] / field[idx]
    return acc


def test_hardening_nulls_map_level_lensing_and_source_response(geom):
    """First-order lensed map T̃ + ∇φ·∇T̃ and first-order source-modulated noise."""
    rng = np.random.default_rng(5)
    cmb = cmb_like()
    wn = white(10.0)
    ctot = cmb + flat_dl(3.0) + wn
    k = KEstimator(geom, flat_dl(3.0), ctot, LMIN, LMAX, Lmax=800)
    lens = LensingEstimator(geom, cmb, ctot, LMIN, LMAX, Lmax=800)
    src = SourceEstimator(geom, ctot, LMIN, LMAX, Lmax=800)
    h_lens = harden_k(k, ["lensing"], cl_grad=cmb)
    h_both = harden_k(k, ["lensing", "sources"], cl_grad=cmb)
    t = _fixed_amplitude(geom, cmb, rng)
    w = _fixed_amplitude(geom, wn, rng)

    def lensed(tt, phi):
        return _first_order_lensing(geom, tt, phi)

    def modulated(nn, sigma):  # n sqrt(1 + σ) ≈ n + n σ / 2
        return geom.map2harm(geom.harm2map(nn) * geom.harm2map(sigma) / 2)

    resp_phi = k.response(lens)
    resp_src = k.response(src) * wn[0]  # coupling of white noise modulated by σ: C^w σ_L
    for ky, kx in [(3, 5), (0, 10), (-4, 8), (2, 1)]:
        idx = (ky % geom.shape[0], kx)
        raw = _linear_response(geom, k, t, lensed, idx)
        assert raw.real == pytest.approx(resp_phi[idx], rel=1e-8)
        for hk in (h_lens, h_both):
            bh = _linear_response(geom, hk, t, lensed, idx)
            assert abs(bh) < 0.05 * abs(raw)
            assert abs(bh) < 1e-8 * abs(raw)  # exact nulling, up to rounding
        raw_s = _linear_response(geom, k, w, modulated, idx)
        assert raw_s.real == pytest.approx(resp_src[idx], rel=1e-8)
        bh_s = _linear_response(geom, h_both, w, modulated, idx)
        assert abs(bh_s) < 1e-8 * abs(raw_s)
        # lensing-only hardening leaves a source response
        assert abs(_linear_response(geom, h_lens, w, modulated, idx)) > 0.1 * abs(raw_s)


def test_hardened_k_unit_response_and_noise(big):
    geom = big
    rng = np.random.default_rng(9)
    pk = flat_dl(30.0)
    cmb = cmb_like()  # enters the lensing weights only: the sky is kSZ + noise, so that the
    ctot = pk + white(3.0)  # modulation is measured at high S/N
    k = KEstimator(geom, pk, ctot, LMIN, LMAX, Lmax=600)
    h_lens = harden_k(k, ["lensing"], cl_grad=cmb)
    h_both = harden_k(k, ["lensing", "sources"], cl_grad=cmb)
    b = Binner(geom, [20, 120, 240, 400, 600])
    cross, auto = [], []
    gauss = {"lens": [], "both": []}
    for _ in range(30):
        t, tau = _modulated_ksz(geom, pk, _tau_spectrum(), rng)
        t = t + gaussian_harm(geom, white(3.0), rng)
        cross.append(b.spectrum(h_lens.reconstruct(t), tau))
        auto.append(b.spectrum(tau))
        tg = gaussian_harm(geom, ctot, rng)
        gauss["lens"].append(b.spectrum(h_lens.reconstruct(tg)))
        gauss["both"].append(b.spectrum(h_both.reconstruct(tg)))
    # unit response to the modulation survives lensing hardening
    ratio = np.sum(cross, axis=0)[:2] / np.sum(auto, axis=0)[:2]
    np.testing.assert_allclose(ratio, 1.0, atol=0.05)
    for name, hk in (("lens", h_lens), ("both", h_both)):
        mean, err = _mean_and_err(gauss[name])
        n_bh = b.bin(hk.n0())
        assert np.all(np.abs(mean - n_bh) < 4 * err), (name, mean / n_bh, err / n_bh)
        # the optimal-estimator formula (R^{-1})_00 agrees with the general one
        np.testing.assert_allclose(n_bh, b.bin(hk.analytic_noise_optimal()), rtol=1e-8)
    # hardening costs noise, source hardening much more
    assert np.all(b.bin(h_lens.n0()) > b.bin(k.n0()))
    assert np.all(b.bin(h_both.n0()) > 2 * b.bin(h_lens.n0()))


def _brute_cross(xs, ys, m):
    """Σ over distinct (i, j, k, l) of Re[X_ij Y_kl*] / (A · m(m-1)(m-2)(m-3))."""
    tot = 0.0
    for i, j, k, l in itertools.permutations(range(m), 4):
        tot = tot + (xs[(i, j)] * np.conj(ys[(k, l)])).real
    return tot


@pytest.mark.parametrize("m", [4, 5])
def test_cross_split_formula_equals_brute_force(m):
    rng = np.random.default_rng(m)
    g = FlatSkyGeometry((48, 48), 4.0)
    pk, ct = flat_dl(3.0), cmb_like() + white(20.0)
    k = KEstimator(g, pk, ct, 800, 1600, Lmax=800)
    kab = KEstimator(g, pk, ct, 800, 1600, cl_tot_b=ct * 1.7, Lmax=800)
    splits = [gaussian_harm(g, ct, rng) for _ in range(m)]
    other = [gaussian_harm(g, ct, rng) for _ in range(m)]
    norm = g.area * m * (m - 1) * (m - 2) * (m - 3)
    norm_w = k.work.area * m * (m - 1) * (m - 2) * (m - 3)
    # symmetric set, auto spectrum
    sym = SplitKSet.from_splits(k, splits)
    pairs = {(i, j): sym.pair(i, j) for i in range(m) for j in range(m) if i != j}
    brute = _brute_cross(pairs, pairs, m) / norm_w
    got = cross_split_power(sym)
    np.testing.assert_allclose(got, brute, rtol=1e-10, atol=1e-12 * np.abs(brute).max())
    # the K_ij themselves are the direct reconstructions of the split pairs
    np.testing.assert_allclose(
        k.legs.to_input(sym.pair(0, 1)), k.reconstruct(splits[0], splits[1]), rtol=1e-12, atol=1e-30
    )
    # asymmetric sets (different leg filters; mixed "data x sim" legs)
    x = SplitKSet.from_splits(kab, splits)
    y = SplitKSet.from_splits(k, splits, other)
    xp = {(i, j): x.pair(i, j) for i in range(m) for j in range(m) if i != j}
    yp = {(i, j): y.pair(i, j) for i in range(m) for j in range(m) if i != j}
    brute = _brute_cross(xp, yp, m) / norm_w
    np.testing.assert_allclose(cross_split_power(x, y), brute, rtol=1e-10,
                               atol=1e-12 * np.abs(brute).max())
    yt = y.transposed()
    brute_t = _brute_cross(xp, {(i, j): yp[(j, i)] for (i, j) in yp}, m) / norm_w
    np.testing.assert_allclose(cross_split_power(x, yt), brute_t, rtol=1e-10,
                               atol=1e-12 * np.abs(brute_t).max())
    assert norm > 0


def test_symmetric_set_cost_in_transforms():
    from ksztri_infer.flatsky import count_transforms

    rng = np.random.default_rng(0)
    g = FlatSkyGeometry((48, 48), 4.0)
    ct = cmb_like() + white(20.0)
    k = KEstimator(g, flat_dl(3.0), ct, 800, 1600, Lmax=800)
    splits = [gaussian_harm(g, ct, rng) for _ in range(4)]
    _ = k.norm_work  # normalisation computed once, beforehand
    with count_transforms() as c:
        SplitKSet.from_splits(k, splits)
    assert c.total == 4 + 6


def test_cross_split_n0_ignores_noise_level(geom):
    """Sims with per-split noise scaled by 1.3: cross-only MC-N0 unchanged, all-pairs moves."""
    rng = np.random.default_rng(21)
    m = 4
    sig = cmb_like() + flat_dl(3.0)
    nsplit = white(150.0)  # per-split noise (coadd: nsplit / m), comparable to the signal
    ctot = sig + nsplit / m
    k = KEstimator(geom, flat_dl(3.0), ctot, LMIN, LMAX, Lmax=800)
    edges = np.linspace(50, 800, 4)
    binner = Binner(k.work, edges)
    b_in = Binner(geom, edges)
    res = {1.0: ([], []), 1.3: ([], [])}
    for scale, (cross, allp) in res.items():
        for _ in range(25):
            s = gaussian_harm(geom, sig, rng)
            splits = [s + scale * gaussian_harm(geom, nsplit, rng) for _ in range(m)]
            cross.append(cross_split_spectrum(SplitKSet.from_splits(k, splits), binner=binner))
            coadd = sum(splits) / m
            allp.append(b_in.spectrum(k.reconstruct(coadd)))
    c1, e1 = _mean_and_err(res[1.0][0])
    c2, e2 = _mean_and_err(res[1.3][0])
    a1, f1 = _mean_and_err(res[1.0][1])
    a2, f2 = _mean_and_err(res[1.3][1])
    assert np.all(np.abs(c1 - c2) < 4 * np.hypot(e1, e2))
    assert np.all((a2 - a1) > 5 * np.hypot(f1, f2))
    # the cross-only N0 is the analytic N0 of the signal alone
    n0_sig = b_in.bin(k.n0(cl_ac=sig, cl_bd=sig, cl_ad=sig, cl_bc=sig))
    c = 0.5 * (c1 + c2)
    assert np.all(np.abs(c - n0_sig) < 4 * np.hypot(e1, e2) / 2 + 0.02 * n0_sig)


def test_too_few_splits_rejected():
    g = FlatSkyGeometry((48, 48), 4.0)
    k = KEstimator(g, flat_dl(3.0), cmb_like() + white(20.0), 800, 1600)
    splits = [np.zeros(g.hshape, complex)] * 3
    with pytest.raises(ValueError, match="at least 4 splits, got 3"):
        SplitKSet.from_splits(k, splits)
    with pytest.raises(ValueError, match="splits_b: .* at least 4 splits, got 3"):
        SplitKSet.from_splits(k, [np.zeros(g.hshape, complex)] * 4, splits)
    with pytest.raises(ValueError, match="splits_b has 5 splits, splits_a has 4"):
        SplitKSet.from_splits(k, [np.zeros(g.hshape, complex)] * 4, [np.zeros(g.hshape, complex)] * 5)


def test_spectrum_to_grid_used_for_norm_is_isotropic(geom):
    # sanity: the filter depends on |l| only
    k = KEstimator(geom, flat_dl(3.0), cmb_like() + white(20.0), LMIN, LMAX, Lmax=600)
    w = k.filter_a
    expect = np.where((geom.lmap >= LMIN) & (geom.lmap <= LMAX),
                      np.sqrt(spectrum_to_grid(flat_dl(3.0), geom.lmap))
                      / spectrum_to_grid(cmb_like() + white(20.0), geom.lmap), 0)
    np.testing.assert_allclose(w, expect, rtol=1e-12)
