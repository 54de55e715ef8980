"""Gauss–Legendre quadrature of correlation functions vs brute-force Wigner-3j sums.

``docs/sphere.md``, "Full-sky normalisations".
"""

import numpy as np
import pytest
from scipy.special import eval_legendre
from sphere_helpers import brute_kernel_sum, threej000_sq

from ksztri_infer.sphere import quadrature as q


def test_threej_closed_form_matches_sympy():
    sympy_wigner = pytest.importorskip("sympy.physics.wigner")
    for l1, l2, L in [(0, 0, 0), (1, 1, 0), (2, 3, 1), (3, 3, 2), (5, 4, 3), (7, 6, 5), (6, 6, 6), (2, 2, 3)]:
        ref = float(sympy_wigner.wigner_3j(l1, l2, L, 0, 0, 0)) ** 2
        assert threej000_sq(l1, l2, L) == pytest.approx(ref, rel=1e-12, abs=1e-15)


def test_gl_nodes_integrate_polynomials_exactly():
    theta, w = q.gl_nodes(7)
    mu = np.cos(theta)
    for k in range(14):
        exact = 2 * np.pi * (1 - (-1) ** (k + 1)) / (k + 1)
        assert np.sum(w * mu**k) == pytest.approx(exact, abs=1e-12)


def test_correlation_and_projection_match_legendre():
    rng = np.random.default_rng(1)
    f = rng.normal(size=30)
    theta, w = q.gl_nodes(40)
    mu = np.cos(theta)
    ell = np.arange(30)
    ref = np.sum((2 * ell[:, None] + 1) / (4 * np.pi) * f[:, None] * eval_legendre(ell[:, None], mu), axis=0)
    np.testing.assert_allclose(q.correlation(f, theta, 1), ref, rtol=1e-12, atol=1e-12)
    g = np.cos(3 * theta) + mu**5
    proj = q.legendre_project(g, theta, w, 20, 1)
    ref = np.array([np.sum(w * g * eval_legendre(L, mu)) for L in range(21)])
    np.testing.assert_allclose(proj, ref, rtol=1e-12, atol=1e-12)


def test_kernel_integral_matches_brute_force_3j():
    """Mixed terms (different lengths, None factors, Casimir powers) at ℓmax = 200 to 1e-6."""
    rng = np.random.default_rng(2)
    lmax, Lmax = 200, 100
    ell = np.arange(lmax + 1, dtype=float)
    p = 1.0 / (ell + 10.0) ** 2 * (1 + 0.3 * rng.random(lmax + 1))
    r = np.exp(-ell / 80.0)
    s = (ell * (ell + 1)) * r[: lmax + 1]
    s = s[:151]  # a shorter factor (ℓ ≤ 150)
    terms = [(1.0, 0, p, r), (-0.5, 1, None, p), (0.25, 2, s, p), (2.0, 0, s, None)]
    got = q.kernel_integral_1d(terms, Lmax, lmax=lmax, nthreads=1)

    def pad(a):
        out = np.zeros(lmax + 1)
        out[: a.size] = a
        return out

    P, R, S, one = pad(p), pad(r), pad(s), np.ones(lmax + 1)

    def kernel(l1, l2, L):
        cas = L * (L + 1.0)
        return (P[l1] * R[l2] - 0.5 * cas * one[l1] * P[l2] + 0.25 * cas**2 * S[l1] * P[l2]
                + 2.0 * S[l1] * one[l2])

    ref = brute_kernel_sum(kernel, lmax, lmax, Lmax)
    np.testing.assert_allclose(got, ref, rtol=1e-6)
    # the terms' positive part alone is a strictly positive sum: the check is not vacuous
    assert np.all(ref[:50] != 0)


def test_node_count_is_sufficient_and_needed():
    """With the stated node count the result is exact; with far fewer it is not."""
    ell = np.arange(61, dtype=float)
    p = 1.0 / (1.0 + ell)
    exact = q.kernel_integral_1d([(1.0, 0, p, p)], 60, nthreads=1)
    theta, w = q.gl_nodes(q.n_nodes(60, 60, 60))
    xi = q.correlation(p, theta, 1)
    np.testing.assert_allclose(q.legendre_project(xi * xi, theta, w, 60, 1), exact, rtol=1e-12)
    theta, w = q.gl_nodes(q.n_nodes(60, 60, 60) - 40)
    xi = q.correlation(p, theta, 1)
    assert np.max(np.abs(q.legendre_project(xi * xi, theta, w, 60, 1) / exact - 1)) > 1e-6
    ref = brute_kernel_sum(lambda a, b, L: p[a] * p[b], 60, 60, 60)
    np.testing.assert_allclose(exact, ref, rtol=1e-10)


def test_bad_inputs():
    with pytest.raises(ValueError, match="lmax must be given"):
        q.kernel_integral_1d([(1.0, 0, None, None)], 10)
    with pytest.raises(ValueError, match="lcasimir"):
        q.kernel_integral_1d([(1.0, 0.5, np.ones(5), None)], 10)
    with pytest.raises(ValueError, match="NaN"):
        q.kernel_integral_1d([(1.0, 0, np.array([1.0, np.nan]), None)], 10)
    assert q.kernel_integral_1d([], 4).shape == (5,)


def test_sht_threads_env(monkeypatch):
    monkeypatch.setenv("KSZTRI_SHT_THREADS", "3")
    assert q.sht_threads() == 3
    monkeypatch.setenv("KSZTRI_SHT_THREADS", "zero")
    with pytest.raises(ValueError, match="KSZTRI_SHT_THREADS"):
        q.sht_threads()
    monkeypatch.delenv("KSZTRI_SHT_THREADS")
    assert q.sht_threads() >= 1
