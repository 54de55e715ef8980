"""The theory templates' normalisation is the estimator's (same filter → same N_L)."""

import numpy as np

from ksztri_infer.estimator import KEstimator
from ksztri_infer.flatsky import Binner, FlatSkyGeometry
from ksztri_infer.theory.clkk import KFilter
from ksztri_infer.theory.filters import act_dr6_like_cltot


def test_kfilter_normalisation_matches_the_2d_grid_estimator():
    cl_tot = act_dr6_like_cltot(6000)
    ell = np.arange(cl_tot.size, dtype=float)
    cl_pksz = 2 * np.pi * 1.8 / np.maximum(ell * (ell + 1), 1.0)
    lmin, lmax = 3000, 4000
    g = FlatSkyGeometry((768, 768), 1.0)  # 12.8 deg: many modes per L bin
    est = KEstimator(g, cl_pksz, cl_tot, lmin, lmax, Lmax=1200)
    filt = KFilter(np.sqrt(cl_pksz), cl_tot, lmin, lmax)
    b = Binner(g, np.arange(30.0, 1230.0, 50.0))  # narrow bins: N_L is curved in L
    grid_inv = b.bin(1.0 / np.where(est.norm > 0, est.norm, np.inf))  # exact 2D convolution
    theory_inv = filt.n_inv(b.mode_centers)
    np.testing.assert_allclose(grid_inv, theory_inv, rtol=0.01)
    # L = 0: the lattice sum over the annulus equals the 1D integral ∫ l dl/2π u² W²
    np.testing.assert_allclose(1.0 / est.norm[0, 0], filt.n0_inv, rtol=0.005)


def test_convention_factors_match_the_estimator_side():
    """KEstimator.convention_factor squared = KFilter.convention_factor (exact finite L)."""
    cl_tot = act_dr6_like_cltot(5000)
    ell = np.arange(cl_tot.size, dtype=float)
    cl_pksz = 2 * np.pi * 1.8 / np.maximum(ell * (ell + 1), 1.0)
    lmin, lmax = 3000, 4000
    g = FlatSkyGeometry((512, 512), 1.0)
    est = KEstimator(g, cl_pksz, cl_tot, lmin, lmax, Lmax=600)
    beam = np.exp(-0.5 * ell * (ell + 1) * (1.4 / 60 / 180 * np.pi / np.sqrt(8 * np.log(2))) ** 2)
    f_ell = (ell / 3500.0) ** 0.5
    filt = KFilter(np.sqrt(cl_pksz), cl_tot, lmin, lmax, beam=beam[: lmax + 1],
                   f_weight=f_ell[: lmax + 1])
    b = Binner(g, np.arange(50.0, 650.0, 100.0))
    for conv in ("unit", "filter", "r24_act", "r24_spt"):
        k_side = b.bin(est.convention_factor(conv, beam=beam, f_ell=f_ell) ** 2)
        t_side = filt.convention_factor(conv, b.mode_centers, exact=True)
        np.testing.assert_allclose(k_side, t_side, rtol=0.005, err_msg=conv)
    # r24_spt = filter for B = F = 1 on the estimator side too (up to the finite-L terms)
    assert np.allclose(b.bin(est.convention_factor("r24_spt") ** 2),
                       b.bin(est.convention_factor("filter") ** 2), rtol=0.03)
