"""A theory C^KK template as the simulator's C^ττ, recovered by the K estimator."""

import numpy as np

from ksztri_infer.estimator import KEstimator
from ksztri_infer.flatsky import Binner
from ksztri_infer.sky.simulator import SkySimulator
from ksztri_infer.theory.templates import fiducial_template

AMP = 0.04  # the template's amplitude in the sky: keeps τ rms ~ 0.2, so 1 + τ > 0


def test_simulated_template_recovered(tmp_path):
    tmpl = fiducial_template()
    lmax_sky = 10000
    ell = np.arange(lmax_sky + 1, dtype=float)
    cl_tt = np.zeros(ell.size)
    sel = (ell >= 2) & (ell <= 2000)
    cl_tt[sel] = AMP * tmpl.at(ell[sel]) * np.exp(-((ell[sel] / 700.0) ** 4))
    np.savez(tmp_path / "tautau.npz", ell=ell, cl=cl_tt)
    off = {"enabled": False}
    cfg = {
        "geometry": {"shape": [768, 768], "res_arcmin": 1.0},
        "lmax": lmax_sky,
        "components": {
            "cmb": off, "late_ksz": off, "tsz": off, "radio": off, "dusty": off,
            "cib_clustered": off,
            "patchy_ksz": {"tautau": {"cl_file": str(tmp_path / "tautau.npz")}},
        },
    }
    sim = SkySimulator(cfg)
    np.testing.assert_allclose(sim.cl_tautau[: ell.size], cl_tt)  # the template went in as is
    g = sim.geometry
    est = KEstimator(g, sim.cl_pksz, sim.cl_pksz, 2000, 5000, Lmax=600)
    b = Binner(g, np.array([40.0, 120.0, 220.0, 320.0]))
    n0 = b.bin(est.n0())
    expect = b.bin(np.interp(g.lmap, ell, cl_tt))
    auto, cross, tt = [], [], []
    for seed in range(8):
        common = sim.draw_common(seed, keep_aux=True)
        assert common["info"]["patchy_ksz_clipped_fraction"] == 0.0
        k = est.reconstruct(common["parts"]["patchy_ksz"])
        auto.append(b.spectrum(k) - n0)
        cross.append(b.spectrum(k, common["tau"]))
        tt.append(b.spectrum(common["tau"]))
    auto = np.array(auto)
    mean, err = auto.mean(0), auto.std(0, ddof=1) / np.sqrt(len(auto))
    # N0-subtracted C^KK equals the injected template within errors
    assert np.all(np.abs(mean - expect) < 3 * err + 0.03 * expect), (mean / expect, err / expect)
    # the test has power where the signal is: the Gaussian error of the mean of 8 sims,
    # (C + N0) sqrt(2 / modes) / sqrt(8), is below a quarter of the signal in the first bins
    # (the sample error of 8 sims scatters by ~25% itself, so it is only checked against it)
    gauss_err = (expect + n0) * np.sqrt(2.0 / b.counts) / np.sqrt(len(auto))
    assert np.all(gauss_err[:2] < 0.25 * expect[:2]), gauss_err / expect
    assert np.all((err > 0.5 * gauss_err) & (err < 2.0 * gauss_err)), err / gauss_err
    # unit response: cross-spectrum with the injected field
    # (ratio − 1 = Σ n τ* / Σ |τ|²: error sqrt(N0 / (C^ττ n_modes)), n_modes = counts/2 per sim)
    ratio = np.sum(cross, axis=0) / np.sum(tt, axis=0)
    sig = np.sqrt(n0 / expect / (0.5 * b.counts * len(auto)))
    assert np.all(np.abs(ratio - 1.0) < 3 * sig), (ratio, sig)
    w = 1 / sig**2  # all bins together: the response to ~3%
    assert abs(np.sum(w * (ratio - 1)) / w.sum()) < 3 / np.sqrt(w.sum()), (ratio, sig)
