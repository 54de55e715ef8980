"""Dot-product kernels on the sphere (``docs/sphere.md``, "Dot products"): every
(L·ℓ₁)^a (L·ℓ₂)^b of degree ≤ 2 against a brute-force Wigner-3j sum, and the spin-1 form
against the Casimir expansion where the latter is still precise."""

from __future__ import annotations

import numpy as np
import pytest
from sphere_helpers import brute_kernel_sum

from ksztri_infer.sphere.dots import dot_kernel_integral_1d

LMAX, LOUT = 120, 60


def _arrays():
    rng = np.random.default_rng(4)
    ell = np.arange(LMAX + 1.0)
    p = 1.0 / (ell + 10.0) ** 2 * (1 + 0.3 * rng.random(LMAX + 1))
    q = np.exp(-ell / 50.0) * (1 + 0.2 * rng.random(LMAX + 1))
    return p, q


@pytest.mark.parametrize("dot", [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)])
def test_each_dot_power_matches_brute_force(dot):
    p, q = _arrays()
    got = dot_kernel_integral_1d([(1.5, 1, dot, p, q)], LOUT, LMAX)

    def kernel(l1, l2, L):
        cas, lam1, lam2 = L * (L + 1.0), l1 * (l1 + 1.0), l2 * (l2 + 1.0)
        d1, d2 = 0.5 * (cas + lam1 - lam2), 0.5 * (cas + lam2 - lam1)
        return 1.5 * cas * d1 ** dot[0] * d2 ** dot[1] * p[l1] * q[l2]

    ref = brute_kernel_sum(kernel, LMAX, LMAX, LOUT)
    np.testing.assert_allclose(got[1:], ref[1:], rtol=1e-8, atol=1e-12 * np.abs(ref).max())
    assert np.abs(ref[1:]).min() > 0


def test_degree_two_is_free_of_the_casimir_cancellation():
    """At ℓ 3000–4000 and L ≤ 10 against a banded brute-force 3j sum (|ℓ₁ − ℓ₂| ≤ L, the dot
    products per pair with λ₁ − λ₂ = (ℓ₁ − ℓ₂)(ℓ₁ + ℓ₂ + 1), exact): the spin-1 form agrees
    to 1e-7; the Casimir expansion of the same sum (six spin-0 terms, the form the leg maps
    use) is off by 1.1e-5 at L = 2 and grows as (ℓ/L)² for larger ℓ or smaller bands,
    which is why integrals use the spin-1 form."""
    from sphere_helpers import threej000_sq

    from ksztri_infer.sphere.quadrature import kernel_integral_1d

    lmax, lout = 4000, 10
    ell = np.arange(lmax + 1.0)
    lam = ell * (ell + 1)
    w = np.where(ell >= 3000, 1.0 / (ell + 1.0) ** 2, 0.0)
    spin1 = dot_kernel_integral_1d([(1.0, 0, (2, 0), w, w)], lout, lmax)
    six = [(0.25, 2, w, w), (0.25, 0, lam**2 * w, w), (0.25, 0, w, lam**2 * w),
           (0.5, 1, lam * w, w), (-0.5, 1, w, lam * w), (-0.5, 0, lam * w, lam * w)]
    expanded = kernel_integral_1d(six, lout, lmax=lmax)
    l1 = np.arange(3000, lmax + 1)[:, None]
    ref = np.zeros(lout + 1)
    for L in range(2, lout + 1):  # test code: a loop over a few L of vectorised pair sums
        l2 = l1 + np.arange(-L, L + 1)[None, :]
        ok = (l2 >= 3000) & (l2 <= lmax)
        l2c = np.clip(l2, 0, lmax)
        dot1 = 0.5 * (L * (L + 1.0) + (l1 - l2c) * (l1 + l2c + 1.0))
        wt = (2 * l1 + 1) * (2 * l2c + 1) / (4 * np.pi) * threej000_sq(l1, l2c, L)
        ref[L] = np.sum(np.where(ok, wt * dot1**2 * w[l1] * w[l2c], 0.0))
    np.testing.assert_allclose(spin1[2:], ref[2:], rtol=1e-7)
    assert np.abs(expanded[2] / ref[2] - 1) > 1e-6  # measured: 1.1e-5
