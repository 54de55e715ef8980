"""Analytic Poisson trispectrum through the K filter (docs/foregrounds.md, "The Poisson
trispectrum through the K filter"), and the simulated ΔC of Poisson-source skies."""

import numpy as np
import pytest

from ksztri_infer.estimator import KEstimator
from ksztri_infer.estimator import kernels as kn
from ksztri_infer.flatsky import FlatSkyGeometry
from ksztri_infer.foregrounds.poisson import PoissonPopulation, poisson_dclkk
from ksztri_infer.foregrounds.templates import build_foreground_templates
from ksztri_infer.measure.kspectra import KPair
from ksztri_infer.sky.sources import PowerLawCounts


def test_flat_trispectrum_is_T_times_N_int_WW_squared():
    """ℓ-independent leg response s: ΔC_L = T [N_L ∫ W_l W_{L−l}]² with T = s⁴ ∫ S⁴ dN/dS."""
    g = FlatSkyGeometry((128, 128), 2.0)
    ell = np.arange(6001.0)
    cl_tot = 1e-5 * (1 + (np.maximum(ell, 1) / 3000.0) ** -3) + 1e-6
    cl_pk = 2 * np.pi / np.maximum(ell * (ell + 1), 1)
    k = KEstimator(g, cl_pk, cl_tot, 1500, 2500, Lmax=400.0)
    edges = [100.0, 200.0, 300.0, 400.0]
    pair = KPair(k, k, ["mv"] * 4, edges)
    s = 3.7  # μK per Jy/sr, one channel, weight 1
    a_legs = {"mv": np.full((1, 6001), s)}
    counts = PowerLawCounts(2.0e4, 2.2, 1e-3, 2e-2)
    pop = PoissonPopulation("x", counts, 150.0, lambda nu: np.ones(1), [1.0])
    got = poisson_dclkk(pair, a_legs, [150.0], [pop])["x"]
    f = kn.integrate(k.work, k.weight_kernel).real * k.norm_work
    want = s**4 * counts.moment(4) * pair.binner.bin(f**2)
    np.testing.assert_allclose(got, want, rtol=1e-10)


@pytest.mark.slow
def test_poisson_only_sky_matches_analytic_template():
    """Radio + dusty sources alone (no subtraction), through the ILC weights of the sky
    with CMB and noise: the simulated ΔC agrees with the analytic template, and with each
    sky's realised trispectrum, within the scatter of the realisations."""
    cfg = {"sky": {"geometry": {"shape": [200, 200], "res_arcmin": 1.2}, "lmax": 8000,
                   "mask": {"apod_arcmin": 25.0},
                   "components": {"tsz": {"enabled": False}, "cib_clustered": {"enabled": False},
                                  "late_ksz": {"enabled": False}, "radio": {"s_max_mjy": 3.0},
                                  "dusty": {"s_max_mjy": 3.0}}},
           "subtract": False, "n_sims": 8, "L_edges": [150.0, 250.0, 350.0],
           "estimators": [{"name": "mv", "legs": ["mv"] * 4},
                          {"name": "one", "legs": ["mv", "tsz_cib_nulled", "mv", "mv"]}]}
    t = build_foreground_templates(cfg)
    for name, rec in t["estimators"].items():
        for pop in ("radio", "dusty"):
            d = rec["components"][pop]
            sims, err, ana = d["samples"], d["dclkk_err"], rec["poisson"][pop]
            snr = np.sqrt(np.sum((ana / err) ** 2))  # a real signal, not a null test
            assert snr > (3.0 if pop == "radio" else 1.5), (name, pop, ana, err)
            chi2 = np.sum(((d["dclkk"] - ana) / err) ** 2)
            assert chi2 < 16.0, (name, pop, d["dclkk"], ana, err)
            real = rec["poisson_realised"][pop]
            diff = sims - real
            z = diff.mean(0) / (diff.std(0, ddof=1) / np.sqrt(len(diff)))
            assert np.all(np.abs(z) < 4), (name, pop, z)
            np.testing.assert_allclose(real.mean(0), ana, rtol=0.3)
        # the nulled leg flips the sign of the radio and dusty responses' product here
        assert np.sign(rec["poisson"]["radio"][0]) == (1 if name == "mv" else -1)
