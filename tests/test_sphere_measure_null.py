"""``ksztri measure`` on a Gaussian CAR sky without modulation (docs/sphere.md, "Measurement
on the sphere"): consistent with zero under the measurement's own covariance. (Its own file,
so that pytest-xdist's ``--dist loadfile`` runs it beside the injected sky's tests.)

Independent route: the χ² against its χ² distribution (the covariance comes from the
measurement's own simulations; the data sky is drawn by the test, not by the
measurement's simulation sets).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from sphere_measure_helpers import car_band, make_car_ilc_dir

from ksztri_infer.measure.pipeline import run_measurement

pytest.importorskip("pixell")

EDGES = [40.0, 100.0, 160.0, 220.0, 280.0]


def _hartlap_icov(m):
    c, cov = np.array(m["clkk"]), np.array(m["cov"])
    n, nb = m["n_sims"], c.size
    return c, np.linalg.inv(cov) * (n - nb - 2) / (n - 1)


@pytest.mark.slow
def test_gaussian_car_sky_is_consistent_with_zero(tmp_path):
    """A 10°×10° equatorial band at 4′, filter ℓ 600–1000: χ² PTE > 0.01; the bias terms
    are far above the errors (the test is not passed trivially); the semi-analytic RDN0 on
    the sphere agrees with the Monte-Carlo one."""
    root = tmp_path / "ilc"
    make_car_ilc_dir(root, seed=11, g=car_band(res=4.0), lmax_sky=2500)
    cfg = {"lmin": 600, "lmax": 1000, "L_edges": EDGES, "band": 200.0, "filter": {"pksz": "flat"},
           "fourier_mask": {"enabled": False}, "sims": {"n_rdn0": 6, "n_cov": 24, "n_transfer": 2, "n_n1": 0}}
    res = run_measurement(root, root / "mask.fits", tmp_path / "out", cfg)
    m = res["measurement"]
    assert m["analysis_grid"]["res_arcmin"] == [8.0]  # analysis lmax 1000 + 140 + 200 on 2160 rows
    c, icov = _hartlap_icov(m)
    chi2 = float(c @ icov @ c)
    assert stats.chi2.sf(chi2, c.size) > 0.01, (chi2, m["clkk"], m["clkk_err"])
    rd, sa = np.array(m["rdn0"]), np.array(m["rdn0_semi_analytic"])
    assert np.all(np.abs(rd) > 1.2 * np.array(m["clkk_err"]) * m["w4"])
    sims = res["arrays"]["rdn0_sims"]
    err = sims.std(axis=0, ddof=1) / np.sqrt(len(sims))
    assert np.all(np.abs(rd - sa) < 4 * err + 0.1 * np.abs(sa)), (rd, sa, err)
    # the simulations' MCN0 is the data's RDN0 to its MC error: the sims have the data's power
    assert np.all(np.abs(np.array(m["mcn0"]) - rd) < 4 * err + 0.1 * np.abs(rd)), (m["mcn0"], rd, err)
