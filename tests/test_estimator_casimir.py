"""The Casimir form of the estimator kernels (``docs/harmonic_backend.md``, "Kernel forms").

On the sphere the lensing coupling is written with symbolic dot products (``Term.dot``),
whose leg maps use L·l₁ = (L² + l₁² − l₂²)/2 (isotropic factors and powers of the Casimir,
``Term.lcasimir``; ``kernels.expand_dots``). On the plane that identity is exact, so the
flat backend evaluating the Casimir form (dots expanded) must reproduce its Cartesian
form: an independent route to the expansion and to every term the sphere's maps use.
"""

from __future__ import annotations

import numpy as np
import pytest

from ksztri_infer.estimator import kernels as kn
from ksztri_infer.estimator.hardening import HardenedEstimator, harden_k
from ksztri_infer.estimator.k import KEstimator
from ksztri_infer.estimator.lensing import LensingEstimator
from ksztri_infer.flatsky import FlatSkyGeometry
from ksztri_infer.seeding import stream


class CasimirLensing(LensingEstimator):
    """The lensing estimator in the sphere's kernel form, on the flat grid."""

    @property
    def form(self):
        return "casimir"


ELL = np.arange(4001.0)
CL = 1e3 * (ELL + 10) ** -2.2
CTOT = CL + 1e-4 * np.exp((ELL / 3000) ** 2)
CPKSZ = 1e-6 * np.ones_like(ELL)


@pytest.fixture(scope="module")
def pair():
    g = FlatSkyGeometry((160, 160), 2.0)
    args = (g, CL, CTOT, 300, 2500)
    return g, LensingEstimator(*args, Lmax=1500), CasimirLensing(*args, Lmax=1500)


def test_casimir_kernel_has_only_isotropic_factors(pair):
    _, cart, cas = pair
    assert all(t.left.mono == (0, 0) and t.right.mono == (0, 0) and t.lmono == (0, 0)
               for t in cas.weight_kernel + cas.coupling_kernel + cas.recon_kernel)
    assert {t.dot for t in cas.coupling_kernel} == {(1, 0), (0, 1)}
    assert all(t.dot == (0, 0) for t in cas.recon_kernel) and any(t.lcasimir == 1 for t in cas.recon_kernel)
    assert any(t.lmono != (0, 0) for t in cart.coupling_kernel)
    assert cart.recon_kernel is cart.weight_kernel


def test_normalisation_n0_and_estimate_agree(pair):
    g, cart, cas = pair
    sel = cart.norm != 0
    assert np.array_equal(sel, cas.norm != 0)
    np.testing.assert_allclose(cas.norm[sel], cart.norm[sel], rtol=1e-7)
    np.testing.assert_allclose(cas.n0()[sel], cart.n0()[sel], rtol=1e-7)
    t = g.gaussian_harm(CTOT, stream(0, "test", "casimir"))
    a, b = cart.reconstruct(t), cas.reconstruct(t)
    assert np.max(np.abs(a - b)) < 1e-7 * np.max(np.abs(a))


def test_hardened_k_agrees_in_both_forms(pair):
    g, cart, cas = pair
    k = KEstimator(g, CPKSZ, CTOT, 300, 2500, Lmax=1500)
    h_cart = harden_k(k, ("lensing",), cl_grad=CL)
    h_cas = HardenedEstimator(k, [cas])
    sel = cart.norm != 0
    np.testing.assert_allclose(h_cas.n0()[sel], h_cart.n0()[sel], rtol=1e-6)
    t = g.gaussian_harm(CTOT, stream(1, "test", "casimir"))
    a, b = h_cart.reconstruct(t), h_cas.reconstruct(t)
    assert np.max(np.abs(a - b)) < 1e-6 * np.max(np.abs(a))


def test_expand_dots_is_the_polynomial_identity():
    """(L·l₁)^a (L·l₂)^b expanded = the product evaluated directly, at random vectors."""
    rng = np.random.default_rng(5)
    l1, L = rng.normal(size=(2, 2))
    l2 = L - l1
    lam = kn.Factor("lam", np.array([l1 @ l1, l2 @ l2]))
    for dot in [(1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (2, 1)]:
        term = kn.Term(kn.Factor("p", np.ones(2)), kn.Factor("q", np.ones(2)), weight=1.5, dot=dot)
        got = 0.0
        for t in kn.expand_dots((term,), lam):
            got += t.weight * (L @ L) ** t.lcasimir * t.left.values[0] * t.right.values[1]
        assert got == pytest.approx(1.5 * (L @ l1) ** dot[0] * (L @ l2) ** dot[1], rel=1e-12)


def test_lcasimir_multiplies_by_L_squared(pair):
    g = pair[0]
    f = kn.Factor("w", g.spectrum_on_grid(np.exp(-ELL / 800)))
    plain = kn.integrate(g, (kn.Term(f, f),))
    with_c = kn.integrate(g, (kn.Term(f, f, lcasimir=1),))
    np.testing.assert_allclose(with_c, plain * g.lmap ** 2, rtol=1e-12, atol=1e-300)
