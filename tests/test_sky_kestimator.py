"""The patchy-kSZ component through the K estimator recovers the injected C^ττ (L ≪ l_min)."""

import numpy as np

from ksztri_infer import estimator as est_mod
from ksztri_infer.flatsky import Binner, FlatSkyGeometry, spectrum_to_grid
from ksztri_infer.sky import patchy_ksz, pksz_spectrum, stream


def test_k_estimator_recovers_injected_tautau():
    g = FlatSkyGeometry((1024, 1024), 1.0)  # 17° patch, fundamental L ≈ 21
    lmin, lmax = 3000.0, 4000.0
    cl_p = pksz_spectrum(6000, d3000=1.0)
    ell = np.arange(6001.0)
    cl_tt = np.where(ell > 0, 2e-5 / (1 + (ell / 150.0) ** 4), 0.0)  # rms τ ≈ 0.24
    est = est_mod.KEstimator(g, cl_p, cl_p, lmin, lmax, Lmax=400.0)
    edges = np.array([40.0, 100.0, 160.0, 240.0, 320.0])
    b = Binner(g, edges)
    cross, auto, inp = [], [], []
    for i in range(3):
        t_h, tau_h, clipped = patchy_ksz(g, cl_p, cl_tt, stream(i, "g"), stream(i, "tau"))
        assert clipped < 1e-3
        k = est.reconstruct(t_h, t_h)
        cross.append(b.spectrum(k, tau_h))
        auto.append(b.spectrum(k))
        inp.append(b.spectrum(tau_h))
    cross, auto, inp = np.mean(cross, 0), np.mean(auto, 0), np.mean(inp, 0)
    # unit response: <K τ*> / <τ τ*> = 1 (same realisations, so cosmic variance of τ cancels);
    # the error per bin is sqrt((C^KK + N0) / (C^ττ n_modes))
    n0 = b.bin(np.asarray(est.n0()).real) if hasattr(est, "n0") else 2 * b.bin(est.norm)
    n_modes = 3 * b.counts / 2  # independent modes (half plane) over 3 sims
    ctt = b.bin(spectrum_to_grid(cl_tt, g.lmap))
    err = np.sqrt((ctt + n0) / ctt / n_modes)
    resp = cross / inp
    assert np.all(np.abs(resp - 1) < 4 * err), (resp, err)
    combined = np.sum(resp / err**2) / np.sum(1 / err**2)
    assert abs(combined - 1) < max(0.1, 4 / np.sqrt(np.sum(1 / err**2)))
    # C^KK − N0 ≈ C^ττ (the trispectrum the estimator is built to measure)
    ckk = auto - n0
    err_auto = np.sqrt(2 / n_modes) * (ctt + n0)
    assert np.all(np.abs(ckk - inp) < 4 * err_auto), (ckk, inp, err_auto)
    # a wrong injected amplitude would be detected: the response is not 0.5 or 2
    assert 0.8 < combined < 1.25
