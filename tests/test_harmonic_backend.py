"""Conformance of harmonic backends to ``ksztri_infer.harmonic.HarmonicBackend``.

Every protocol method is checked against an independent route (``docs/harmonic_backend.md``,
"Conformance test"): brute-force numpy sums over every mode of the full plane, direct
counts and means, explicit multiplications, Monte-Carlo power. A backend enters through a
:class:`Case` in :data:`CASES`: the geometry plus its *oracles* — the full set of modes
of a map computed without the backend's own harmonic machinery (flat: ``numpy.fft.fft2``
on the full plane), the pixel areas, the Fourier-mode-mask stripes and a brute-force
estimator integral. A second backend (curved sky) adds its own case (e.g. all (ℓ, m) of
``ducc0`` ``map2alm``, CAR ring areas, Wigner-3j sums) and every test runs on it too.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np
import pytest

from ksztri_infer.estimator import kernels as kn
from ksztri_infer.flatsky import FlatSkyGeometry
from ksztri_infer.harmonic import HarmonicBackend, is_backend
from ksztri_infer.seeding import stream
from ksztri_infer.sphere import CarGeometry


@dataclass
class Case:
    """A backend under test and its independent routes.

    ``full_modes(g, m)`` → ``(ell, a)``: every mode of the full harmonic plane of map ``m``
    (flat: Δ² FFT over the whole plane), so that ⟨Re a b*⟩/``norm`` per mode is C_ℓ;
    ``harm_ref(g, m)``: ``map2harm(m)`` computed independently; ``pixel_weights(g)``: pixel
    areas (for w_n); ``fmask_full(g, lx_cut, ly_cut)``: the Fourier-mode mask on the full
    modes, in ``full_modes`` order; ``kernel_ref(work, fa, fb, xa, xb, Lmax)`` → (selected
    modes, values): ∫ d²l/(2π)² a(l) x_a(l) b(L−l) x_b(L−l) by a direct sum.
    ``random_map(g, seed)``: a test map (flat: white noise; sphere: band-limited, so that
    transforms round-trip); ``filter_ref(g, m, cl)``: the map filtered by ``cl`` on every
    mode; ``integrate_norm(g)``: the denominator of ``integrate``'s mode sum (flat A, sphere
    4π); ``check_estimator_grid(g, lmax, Lmax)``: the grid's alias-free condition;
    ``fieldless_is_integral``: whether ``combine_legs`` of fieldless legs is the kernel
    integral itself (flat; the sphere's pole-delta legs give √((2L+1)/4π) I_L at M = 0,
    tested in ``tests/test_sphere_backend.py``). A backend whose ``fmask_full`` is None has
    no Fourier-mode mask of its harmonic array (``fourier_mask`` raises ValueError).
    """

    name: str
    make: Callable
    full_modes: Callable
    harm_ref: Callable
    pixel_weights: Callable
    fmask_full: Callable
    kernel_ref: Callable
    norm: Callable
    random_map: Callable = None
    filter_ref: Callable = None
    integrate_norm: Callable = None
    check_estimator_grid: Callable = None
    fieldless_is_integral: bool = True


# ------------------------------------------------------------------ flat oracles
def _flat_freqs(g):
    dy, dx = g.res_yx
    ly = 2 * np.pi * np.fft.fftfreq(g.shape[0], dy)
    lx = 2 * np.pi * np.fft.fftfreq(g.shape[1], dx)
    return np.meshgrid(ly, lx, indexing="ij")


def _flat_full_modes(g, m):
    lyf, lxf = _flat_freqs(g)
    a = g.pixel_area * np.fft.fft2(m)
    return np.hypot(lyf, lxf).ravel(), a.ravel()


def _flat_harm_ref(g, m):
    return (g.pixel_area * np.fft.fft2(m))[:, : g.shape[1] // 2 + 1]


def _flat_fmask_full(g, lx_cut, ly_cut):
    lyf, lxf = _flat_freqs(g)
    return ((np.abs(lxf) >= lx_cut) & (np.abs(lyf) >= ly_cut)).ravel()


def _flat_kernel_ref(work, fa, fb, xa, xb, Lmax):
    """Σ_l a(|l|) x_a(l) b(|L−l|) x_b(L−l) / A over integer lattice vectors (no wrap), for
    the half-plane modes |L| ≤ Lmax; fa, fb vanish beyond lmax < Nyquist."""
    ny, nx = work.shape
    dly, dlx = work.fundamental
    full_a = np.ones(work.shape) if xa is None else work.pixel_area * np.fft.fft2(work.harm2map(xa))
    full_b = np.ones(work.shape) if xb is None else work.pixel_area * np.fft.fft2(work.harm2map(xb))
    lmax = max(fa.size, fb.size) - 1
    ky = np.arange(-int(lmax / dly) - 1, int(lmax / dly) + 2)
    kx = np.arange(-int(lmax / dlx) - 1, int(lmax / dlx) + 2)
    KY, KX = np.meshgrid(ky, kx, indexing="ij")

    def val(f, full, iy, ix):
        ell = np.hypot(iy * dly, ix * dlx)
        return np.interp(ell, np.arange(f.size), f, right=0.0) * full[iy % ny, ix % nx]

    sel = work.lmap <= Lmax
    out = np.zeros(work.hshape, complex)
    jy_all = np.where(np.arange(ny) <= ny // 2, np.arange(ny), np.arange(ny) - ny)
    for r, c in zip(*np.nonzero(sel)):
        jy, jx = jy_all[r], c
        out[r, c] = np.sum(val(fa, full_a, KY, KX) * val(fb, full_b, jy - KY, jx - KX)) / work.area
    return sel, out


def _flat_random_map(g, seed):
    return np.random.default_rng(seed).standard_normal(g.shape)


def _flat_filter_ref(g, m, cl):
    ell, _ = _flat_full_modes(g, m)
    full = np.fft.fft2(m) * np.interp(ell, np.arange(cl.size), cl, right=0.0).reshape(g.shape)
    return np.fft.ifft2(full).real


def _flat_check_estimator_grid(g, lmax, Lmax):
    w = g.estimator_grid(lmax, Lmax)
    assert w.nyquist >= lmax + 0.5 * Lmax and np.isclose(w.area, g.area, rtol=1e-12)
    assert g.estimator_grid(lmax, Lmax, crop=False) is g
    assert g.estimator_grid(0.9 * g.nyquist, 0.9 * g.nyquist, crop=False).nyquist >= 1.35 * g.nyquist


FLAT = dict(full_modes=_flat_full_modes, harm_ref=_flat_harm_ref,
            pixel_weights=lambda g: np.ones(g.shape), fmask_full=_flat_fmask_full,
            kernel_ref=_flat_kernel_ref, norm=lambda g: g.area, random_map=_flat_random_map,
            filter_ref=_flat_filter_ref, integrate_norm=lambda g: g.area,
            check_estimator_grid=_flat_check_estimator_grid)


# ---------------------------------------------------------------- sphere oracles
def _fejer1_weights(n):
    """Fejér's first rule on θ_k = (k + ½)π/n for ∫_{-1}^{1} f(μ) dμ (exact for degree < n)."""
    theta = (np.arange(n) + 0.5) * np.pi / n
    j = np.arange(1, n // 2 + 1)
    terms = np.cos(2 * j[:, None] * theta[None, :]) / (4 * j[:, None] ** 2 - 1)
    return 2.0 / n * (1 - 2 * np.sum(terms, axis=0))


@lru_cache(maxsize=8)
def _ylm(shape, dec_ra, lmax):
    """(ℓ, m, Y_ℓm) for m ≥ 0 in healpy order at the pixel centres, (nalm, npix), by scipy."""
    from scipy.special import sph_harm_y

    dec, ra = (np.radians(np.asarray(a)) for a in dec_ra)
    D, R = np.meshgrid(dec, ra, indexing="ij")
    ell = np.concatenate([np.arange(m, lmax + 1) for m in range(lmax + 1)])
    em = np.concatenate([np.full(lmax + 1 - m, m) for m in range(lmax + 1)])
    theta, phi = (np.pi / 2 - D).ravel()[None, :], R.ravel()[None, :]
    return ell, em, sph_harm_y(ell[:, None], em[:, None], theta, phi)


_YLM = {}


def _sph_ylm(g, lmax=None):
    key = (g.grid_token, g.lmax if lmax is None else lmax)
    if key not in _YLM:
        dec, ra = g.dec_ra()
        _YLM[key] = _ylm(tuple(g.shape), (tuple(dec), tuple(ra)), key[1])
    return _YLM[key]


def _sph_quad_weights(g):
    """Full-sky Fejér-1 ring weights × 2π/nφ, in the map's row order (by declination)."""
    dec, _ = g.dec_ra()
    w = _fejer1_weights(g.shape[0]) * 2 * np.pi / g.shape[1]  # by θ, north first
    return w[np.argsort(np.argsort(-dec))]


def _sph_harm_ref(g, m, lmax=None):
    _, _, y = _sph_ylm(g, lmax)
    wm = (_sph_quad_weights(g)[:, None] * np.asarray(m)).ravel()
    return np.conj(y @ wm)  # wm real: Σ Y* w m without a conjugated copy of Y


def _sph_synth(g, a, lmax=None):
    _, em, y = _sph_ylm(g, lmax)
    return ((np.where(em == 0, 1.0, 2.0) * a) @ y).real.reshape(g.shape)


def _sph_full_modes(g, m):
    ell, em, _ = _sph_ylm(g)
    a = _sph_harm_ref(g, m)
    neg = em > 0
    return (np.concatenate([ell, ell[neg]]).astype(float),
            np.concatenate([a, (-1.0) ** em[neg] * np.conj(a[neg])]))


def _sph_random_map(g, seed):
    ell, em, _ = _sph_ylm(g)
    rng = np.random.default_rng(seed)
    a = rng.standard_normal(ell.size) + 1j * rng.standard_normal(ell.size)
    return _sph_synth(g, np.where(em == 0, a.real, a))


def _sph_filter_ref(g, m, cl):
    ell, _, _ = _sph_ylm(g)
    return _sph_synth(g, _sph_harm_ref(g, m) * np.interp(ell, np.arange(cl.size), cl, right=0.0))


def _sph_pixel_weights(g):
    dec, _ = g.dec_ra()
    dd, dra = (np.radians(abs(c)) for c in g.wcs.wcs.cdelt[::-1])
    d = np.radians(dec)
    ring = dra * (np.sin(np.minimum(d + dd / 2, np.pi / 2)) - np.sin(np.maximum(d - dd / 2, -np.pi / 2)))
    return np.repeat(ring[:, None], g.shape[1], axis=1)


def _sph_kernel_ref(work, fa, fb, xa, xb, Lmax):
    """No fields: the brute-force Wigner-3j sum (log-gamma closed form); fields: a_LM of the
    product of the two legs on a fine full-sky grid, by brute-force Y_ℓm sums with Fejér-1
    weights (exact: more rows than the integrand's degree 2 lmax + Lmax)."""
    from sphere_helpers import brute_kernel_sum

    Lmax = int(Lmax)
    sel = work.lmap <= Lmax
    out = np.zeros(work.hshape, complex)
    if xa is None:
        il = brute_kernel_sum(lambda l1, l2, L: fa[l1] * fb[l2], fa.size - 1, fb.size - 1, Lmax)
        out[sel] = il[work.lmap[sel].astype(int)]
        return sel, out
    fine = CarGeometry.from_footprint(10800 / (2 * work.lmax + Lmax + 2), lmax=work.lmax)
    ell, _, _ = _sph_ylm(fine)
    pa = np.interp(ell, np.arange(fa.size), fa, right=0.0)
    pb = np.interp(ell, np.arange(fb.size), fb, right=0.0)
    prod = _sph_synth(fine, pa * xa) * _sph_synth(fine, pb * xb)
    out[sel] = _sph_harm_ref(fine, prod, Lmax)
    return sel, out


def _sph_check_estimator_grid(g, lmax, Lmax):
    w = g.estimator_grid(lmax, Lmax)
    assert w.lmax >= lmax and w.out_lmax == int(np.ceil(Lmax)) and w.pixel_nyquist >= 2 * lmax + Lmax + 1
    assert w.fullsky and np.isclose(w.footprint_area_sr, g.footprint_area_sr, rtol=1e-12)
    assert g.estimator_grid(lmax, Lmax, crop=False) is g
    big = g.estimator_grid(0.9 * g.nyquist, 0.9 * g.nyquist, crop=False)
    assert big is not g and big.pixel_nyquist >= 2.7 * g.nyquist + 1 and big.out_lmax >= 0.9 * g.nyquist


SPHERE = dict(full_modes=_sph_full_modes, harm_ref=_sph_harm_ref, pixel_weights=_sph_pixel_weights,
              fmask_full=None, kernel_ref=_sph_kernel_ref, norm=lambda g: 1.0,
              random_map=_sph_random_map, filter_ref=_sph_filter_ref,
              integrate_norm=lambda g: 4 * np.pi, check_estimator_grid=_sph_check_estimator_grid,
              fieldless_is_integral=False)

CASES = [
    Case("flat-square-pixels", lambda: FlatSkyGeometry((36, 40), 4.0), **FLAT),
    Case("flat-odd-nx-rect-pixels", lambda: FlatSkyGeometry((30, 27), (3.0, 4.5)), **FLAT),
    Case("sphere-car-fullsky", lambda: CarGeometry.from_footprint(10800 / 42, lmax=20), **SPHERE),
]


@pytest.fixture(params=CASES, ids=[c.name for c in CASES])
def case(request):
    return request.param


def _cl(lmax, slope=2.0, knee=800.0):
    ell = np.arange(lmax + 1, dtype=float)
    cl = 1e-3 * (1 + (knee / np.maximum(ell, 1.0)) ** slope)
    cl[0] = 0.0
    return cl


def _edges(g, n=6):
    top = 0.95 * float(g.lmap.max())
    return np.linspace(1.5 * max(g.fundamental), top, n + 1)


def _brute_binned(ell, values, edges, keep=None):
    keep = np.ones(ell.size, bool) if keep is None else keep
    idx = np.digitize(ell, edges) - 1
    ok = keep & (ell >= edges[0]) & (ell < edges[-1])
    counts = np.bincount(idx[ok], minlength=edges.size - 1).astype(float)
    sums = np.bincount(idx[ok], weights=values[ok], minlength=edges.size - 1)
    return counts, sums


# ------------------------------------------------------------------ the protocol
def test_the_backend_implements_the_protocol(case):
    g = case.make()
    assert isinstance(g, HarmonicBackend)
    assert is_backend(g)
    assert not is_backend(np.zeros(3)) and not isinstance(object(), HarmonicBackend)
    assert g.lmap.shape == tuple(g.hshape) and not g.lmap.flags.writeable
    assert np.all(g.lmap >= 0) and g.nyquist > 0 and g.area > 0
    assert len(g.fundamental) == 2 and min(g.fundamental) > 0
    assert isinstance(g.grid_token, str) and hash(g.grid_key) == hash(case.make().grid_key)
    assert g.same_grid(case.make()) and not g.same_grid(g.resampled(0.5 * g.nyquist))


def test_transforms_against_the_direct_transform(case):
    g = case.make()
    m = case.random_map(g, 1)
    h = g.map2harm(m)
    assert h.shape == tuple(g.hshape)
    assert np.allclose(h, case.harm_ref(g, m), rtol=1e-12, atol=1e-12 * np.abs(h).max())
    assert np.allclose(g.harm2map(h), m, rtol=0, atol=1e-12)
    assert np.allclose(g.harm2map(h.copy(), check=False, overwrite=True), m, rtol=0, atol=1e-12)


def test_checks_name_the_bad_input(case):
    g = case.make()
    with pytest.raises(ValueError, match="thing has shape"):
        g.check_map(np.zeros((3, 3)), "thing")
    bad = np.zeros(g.shape)
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match="thing contains NaN"):
        g.check_map(bad, "thing")
    with pytest.raises(ValueError, match="field has shape"):
        g.check_harm(np.zeros(g.shape, complex) if tuple(g.shape) != tuple(g.hshape) else np.zeros(3),
                     "field")


def test_spectrum_on_grid_and_filtering_against_explicit_multiplication(case):
    g = case.make()
    cl = _cl(int(0.7 * g.lmap.max()))
    on = g.spectrum_on_grid(cl)
    assert np.array_equal(on, np.interp(g.lmap, np.arange(cl.size), cl, right=0.0))
    held = g.spectrum_on_grid(cl, fill=None)
    assert np.all(held[g.lmap > cl.size - 1] == cl[-1])
    gauss = g.spectrum_on_grid(lambda ell: np.exp(-0.5 * (ell / 900.0) ** 2))
    assert np.array_equal(gauss, np.exp(-0.5 * (g.lmap / 900.0) ** 2))
    # filtering by a 1D spectrum = multiplying every full-plane mode by it
    m = case.random_map(g, 2)
    got = g.harm2map(g.filter_harm(g.map2harm(m), cl))
    assert np.allclose(got, case.filter_ref(g, m, cl), rtol=0, atol=1e-12 * np.abs(got).max())
    h = g.map2harm(m)
    assert np.array_equal(g.filter_harm(h, cl), h * on)


def test_binned_cross_power_and_mode_counts_against_brute_force(case):
    g = case.make()
    ma, mb = case.random_map(g, 3), case.random_map(g, 4)
    edges = _edges(g)
    ell, a = case.full_modes(g, ma)
    _, b = case.full_modes(g, mb)
    counts, sums = _brute_binned(ell, (a * np.conj(b)).real / case.norm(g), edges)
    centres, cl, got_counts = g.binned_spectrum(g.map2harm(ma), g.map2harm(mb), edges)
    assert np.array_equal(got_counts, counts)
    assert np.array_equal(g.mode_counts(edges), counts)
    assert np.allclose(cl, sums / counts, rtol=1e-10, atol=0)
    assert np.allclose(centres, 0.5 * (edges[1:] + edges[:-1]))
    binner = g.binner(edges)
    assert np.allclose(binner.spectrum(g.map2harm(ma), g.map2harm(mb)), sums / counts, rtol=1e-10)
    _, lsum = _brute_binned(ell, ell, edges)
    assert np.allclose(binner.mode_centers, lsum / counts, rtol=1e-12)
    # the per-mode power averages to the binned spectrum
    assert np.allclose(binner.bin(g.power(g.map2harm(ma), g.map2harm(mb))), sums / counts, rtol=1e-10)


def test_integrate_against_a_direct_sum(case):
    g = case.make()
    cl = _cl(int(0.8 * g.lmap.max()))
    ell, _ = case.full_modes(g, np.zeros(g.shape))
    direct = np.sum(np.interp(ell, np.arange(cl.size), cl, right=0.0)) / case.integrate_norm(g)
    assert np.isclose(g.integrate(g.spectrum_on_grid(cl)), direct, rtol=1e-12)


def test_fourier_mask_against_the_stripes_of_the_full_plane(case):
    g = case.make()
    if case.fmask_full is None:  # a map-space operation on this backend
        with pytest.raises(ValueError, match="apply_fourier_mask"):
            g.fourier_mask()
        return
    lx_cut, ly_cut = 1.5 * g.fundamental[1], 2.5 * g.fundamental[0]
    fm = g.fourier_mask(lx_cut, ly_cut)
    assert fm.dtype == bool and fm.shape == tuple(g.hshape) and fm.any() and not fm.all()
    edges = _edges(g)
    ma = case.random_map(g, 5)
    ell, a = case.full_modes(g, ma)
    keep = case.fmask_full(g, lx_cut, ly_cut)
    counts, sums = _brute_binned(ell, np.abs(a) ** 2 / case.norm(g), edges, keep)
    assert np.array_equal(g.mode_counts(edges, mode_mask=fm), counts)
    _, cl, _ = g.binned_spectrum(g.map2harm(ma), edges=edges, mode_mask=fm)
    assert np.allclose(cl, sums / counts, rtol=1e-10)
    # the ACT cuts by default
    assert np.array_equal(g.fourier_mask(), g.fourier_mask(90.0, 50.0))


def test_wn_against_the_direct_mean(case):
    g = case.make()
    mask = np.clip(np.random.default_rng(6).uniform(-0.2, 1.2, g.shape), 0, 1)
    w = case.pixel_weights(g)
    for n in (1, 2, 4):
        assert np.isclose(g.wn(mask, n), np.sum(w * mask**n) / np.sum(w), rtol=1e-12)


def test_gaussian_field_power_matches_its_input_within_monte_carlo_error(case):
    g = case.make()
    cl = _cl(int(g.lmap.max()) + 1)
    edges = _edges(g, 5)
    n = 300
    ell, _ = case.full_modes(g, np.zeros(g.shape))
    counts, target = _brute_binned(ell, np.interp(ell, np.arange(cl.size), cl), edges)
    target = target / counts
    acc = 0.0
    for i in range(n):
        m = g.harm2map(g.gaussian_harm(cl, stream(11, "conformance", i)))
        e, a = case.full_modes(g, m)
        _, s = _brute_binned(e, np.abs(a) ** 2 / case.norm(g), edges)
        acc = acc + s / counts
    mean = acc / n
    sigma = target * np.sqrt(2.0 / (n * counts))  # Hermitian pairs: counts/2 independent modes
    assert np.all(np.abs(mean - target) < 5 * sigma), (mean / target, sigma / target)
    # the same stream, the same field
    assert np.array_equal(g.gaussian_harm(cl, stream(11, "x")), g.gaussian_harm(cl, stream(11, "x")))


def test_correlated_fields_have_their_cross_spectra(case):
    g = case.make()
    c11, c22 = _cl(int(g.lmap.max()) + 1), _cl(int(g.lmap.max()) + 1, slope=1.0)
    cls = np.array([[c11, 0.6 * np.sqrt(c11 * c22)], [0.6 * np.sqrt(c11 * c22), c22]])
    factor = g.correlated_field_factor(cls)
    edges = _edges(g, 4)
    b = g.binner(edges)
    n = 200
    acc = np.zeros((3, b.nbins))
    for i in range(n):
        x, y = factor.draw(stream(12, "corr", i))
        acc += [b.spectrum(x), b.spectrum(y), b.spectrum(x, y)]
    got = acc / n
    want = [b.bin(g.spectrum_on_grid(c)) for c in (c11, c22, cls[0, 1])]
    for k in range(3):
        sigma = np.sqrt(want[0] * want[1] if k == 2 else want[k] ** 2) * np.sqrt(2.0 / (n * b.counts))
        assert np.all(np.abs(got[k] - want[k]) < 5 * sigma), k


def test_resampling_keeps_the_modes_it_can_hold(case):
    g = case.make()
    need = 0.45 * g.nyquist
    t = g.resampled(need)
    assert t.nyquist >= need and np.prod(t.shape) < np.prod(g.shape)
    assert np.isclose(t.area, g.area, rtol=1e-12)
    cl = _cl(int(0.9 * need))  # band-limited below the coarse grid's Nyquist
    h = g.gaussian_harm(cl, stream(13, "resample"))
    ht = g.transfer_harm(h, t)
    assert ht.shape == tuple(t.hshape)
    assert np.array_equal(t.transfer_harm(ht, g), h)
    edges = np.linspace(1.5 * max(g.fundamental), 0.9 * need, 5)
    assert np.allclose(t.binned_spectrum(ht, edges=edges)[1], g.binned_spectrum(h, edges=edges)[1],
                       rtol=1e-12)
    assert g.resampled(2 * g.nyquist).nyquist >= 2 * g.nyquist
    assert g.resampled(g.nyquist).nyquist >= g.nyquist


def test_estimator_grid_is_alias_free(case):
    g = case.make()
    case.check_estimator_grid(g, 0.4 * g.nyquist, 0.3 * g.nyquist)


def _factors(work, lmax):
    fa = _cl(int(lmax))
    fb = np.exp(-np.arange(int(lmax) + 1) / (0.3 * lmax))
    return fa, fb, kn.Factor("a", work.spectrum_on_grid(fa)), kn.Factor("b", work.spectrum_on_grid(fb))


def test_kernel_integral_against_a_direct_sum(case):
    g = case.make()
    lmax, Lmax = 0.35 * g.nyquist, 0.25 * g.nyquist
    work = g.estimator_grid(lmax, Lmax)
    fa, fb, pa, pb = _factors(work, lmax)
    got = work.kernel_integral((kn.Term(pa, pb),))
    sel, want = case.kernel_ref(work, fa, fb, None, None, Lmax)
    assert np.isrealobj(got) and got.shape == tuple(work.hshape)
    assert np.allclose(got[sel], want[sel].real, rtol=1e-10, atol=1e-12 * np.abs(want).max())


def test_leg_maps_and_combine_legs_against_a_direct_sum(case):
    g = case.make()
    lmax, Lmax = 0.35 * g.nyquist, 0.25 * g.nyquist
    work = g.estimator_grid(lmax, Lmax)
    fa, fb, pa, pb = _factors(work, lmax)
    x = work.map2harm(case.random_map(work, 7))
    y = work.map2harm(case.random_map(work, 8))
    maps_a = work.leg_maps([pa], x)
    maps_b = work.leg_maps([pb], y)
    assert np.allclose(maps_a[pa.key], work.harm2map(pa.values * x), rtol=0, atol=1e-13)
    kernel = (kn.Term(pa, pb),)
    got = work.combine_legs(kernel, maps_a, maps_b)
    sel, want = case.kernel_ref(work, fa, fb, x, y, Lmax)
    assert np.allclose(got[sel], want[sel], rtol=1e-10, atol=1e-12 * np.abs(want[sel]).max())
    # without fields the combination is the kernel's integral; a cache is filled, not rebuilt
    cache = work.leg_maps([pa])
    assert work.leg_maps([pa], cache=cache) is cache
    if case.fieldless_is_integral:
        assert np.allclose(work.combine_legs(kernel, cache, work.leg_maps([pb])).real,
                           work.kernel_integral(kernel), rtol=0, atol=1e-14)
    # compact outputs: the same modes
    modes = work.compact_modes(Lmax)
    low = work.lmap <= Lmax
    assert modes.size == int(low.sum())
    assert np.array_equal(modes.expand(modes.take(got)), np.where(low, got, 0))
    compact = work.combine_legs(kernel, maps_a, maps_b, modes)
    assert np.allclose(compact, modes.take(got), rtol=1e-12, atol=1e-12 * np.abs(got[low]).max())


def test_binning_of_compact_vectors(case):
    g = case.make()
    l_cut = 0.6 * g.nyquist
    modes = g.compact_modes(l_cut)
    edges = np.linspace(1.5 * max(g.fundamental), l_cut, 5)
    b = g.binner(edges)
    p = g.power(g.map2harm(case.random_map(g, 9)))
    assert np.allclose(b.on_modes(modes).bin(modes.take(p)), b.bin(p), rtol=1e-13)


def test_smooth_power_keeps_constants_and_sigma_zero(case):
    g = case.make()
    p = g.power(g.map2harm(case.random_map(g, 10)))
    assert np.allclose(g.smooth_power(np.full(g.hshape, 3.0), 2.0), 3.0, rtol=1e-13)
    assert np.allclose(g.smooth_power(p, 0.0), p)
    s = g.smooth_power(p, 2.0)
    assert s.shape == p.shape and s.std() < p.std()
