"""``ksztri measure`` on CAR skies end to end (docs/sphere.md, "Measurement on the sphere"):
an injected modulation g·sqrt(1+τ) of known C^ττ is recovered, and the flat and curved
pipelines agree on the same files (the Gaussian null: ``test_sphere_measure_null.py``).

Independent routes: the null's χ² against its χ² distribution (the covariance comes from
the measurement's own simulations; the data sky is drawn by the test, not by the
measurement's simulation sets); the injection against the C^KK the injected τ implies
(b² C^ττ for sky power b × the filter's C^pkSZ, the unit-response convention of
docs/measurement.md) — the transfer, mean field and RDN0 must all be right on the sphere
for it to come out at A = 1.
"""

from __future__ import annotations

import numpy as np
import pytest
from measure_helpers import signal_cl
from sphere_measure_helpers import car_band, make_car_ilc_dir

from ksztri_infer.measure.pipeline import run_measurement
from ksztri_infer.theory.filters import filter_pksz

pytest.importorskip("pixell")

def _hartlap_icov(m):
    c, cov = np.array(m["clkk"]), np.array(m["cov"])
    n, nb = m["n_sims"], c.size
    return c, np.linalg.inv(cov) * (n - nb - 2) / (n - 1)


INJ_EDGES = [100.0, 160.0, 220.0, 280.0]
INJ_CFG = {"lmin": 800, "lmax": 2000, "L_edges": INJ_EDGES, "band": 200.0, "filter": {"pksz": "flat"},
           "fourier_mask": {"enabled": False}, "sims": {"n_rdn0": 8, "n_cov": 16, "n_transfer": 4, "n_n1": 0}}
BOOST, AMP, LSKY = 30.0, 1.73e-5, 3500


@pytest.fixture(scope="module")
def injected(tmp_path_factory):
    """A kSZ-dominated 10°×10° CAR sky at 2′ (C^pkSZ 30× the filter's) modulated by τ of rms
    0.35 at 30 ≤ L < 300, and its curved measurement with filter ℓ 800–2000: (ILC folder,
    the kept τ/mask/sky geometry, the measurement's result)."""
    tmp = tmp_path_factory.mktemp("car_injected")
    ell = np.arange(LSKY + 1.0)
    cl_pksz = filter_pksz("flat", LSKY) * BOOST
    cl_tt = np.where((ell >= 30) & (ell < 300), AMP, 0.0)
    kept = {}
    make_car_ilc_dir(tmp / "ilc", seed=5, g=car_band(res=2.0), noise_uk=5.0, cl_sig=0.02 * signal_cl(LSKY),
                     tau=(cl_pksz, cl_tt), lmax_sky=LSKY, keep=kept)
    res = run_measurement(tmp / "ilc", tmp / "ilc" / "mask.fits", tmp / "out", INJ_CFG)
    return tmp / "ilc", kept, res


@pytest.mark.slow
def test_injected_modulation_on_a_car_sky_is_recovered(injected):
    """The expectation is this sky's own τ: b² × the binned power of m²τ over w4 (the
    unit-response K̂ of docs/measurement.md sees m²·bτ), so the test is free of the τ
    field's cosmic variance. The amplitude fitted with the measurement's covariance is 1
    within 3σ, and σ_A < 0.3. (The bins start at L = 100: below it, at ≤ 3× the band's
    fundamental, the first bin comes out high; docs/sphere.md, "Measurement on the sphere".)"""
    _, kept, res = injected
    m = res["measurement"]
    sky, mask = kept["sky"], kept["mask"]
    realised = sky.binner(INJ_EDGES).spectrum(sky.map2harm(mask**2 * kept["tau"])) / sky.wn(mask, 4)
    t = BOOST**2 * realised
    c, icov = _hartlap_icov(m)
    sigma = float(t @ icov @ t) ** -0.5
    a = float(t @ icov @ c) * sigma**2
    assert sigma < 0.3, (sigma, m["clkk"], m["clkk_err"])
    assert abs(a - 1.0) < 3 * sigma, (a, sigma, m["clkk"], t)


def _mc_error(res):
    """The Monte-Carlo error of the debiased C^KK per bin: the RDN0 simulations' scatter over
    √n (÷ w4 T_L) and the transfer's error on the measured value, in quadrature."""
    m, a = res["measurement"], res["arrays"]
    s, t = a["rdn0_sims"], np.array(m["transfer"])
    e_rd = s.std(axis=0, ddof=1) / np.sqrt(len(s)) / m["w4"] / t
    e_t = np.abs(np.array(m["clkk"])) * np.array(m["transfer_err"]) / t
    return np.hypot(e_rd, e_t)


@pytest.mark.slow
def test_flat_and_curved_pipelines_agree_on_the_same_maps(injected, tmp_path):
    """The same CAR files of the 10° equatorial band read as a flat patch (``KSZBACK =
    'flat'``: the flat reader, FFTs, the flat normalisation) and as the sphere: the debiased
    C^KK per bin agree within 3× the Monte-Carlo error of their difference (the data are
    the same; the simulations, the normalisations and the transfer are each pipeline's own)."""
    import shutil

    from astropy.io import fits

    ilc, _, curved = injected
    flat = tmp_path / "flat"
    shutil.copytree(ilc, flat)
    for f in flat.rglob("*.fits"):
        with fits.open(f, mode="update") as h:
            h[0].header["KSZBACK"] = "flat"
    res = run_measurement(flat, flat / "mask.fits", tmp_path / "out", INJ_CFG)
    # the flat backend ran: w4 is the patch mean of m⁴ there, Σ a m⁴/4π on the sphere
    assert res["measurement"]["w4"] > 0.1 and curved["measurement"]["w4"] < 0.01
    cf, cc = np.array(res["measurement"]["clkk"]), np.array(curved["measurement"]["clkk"])
    sigma = np.hypot(_mc_error(res), _mc_error(curved))
    assert np.all(np.abs(cf - cc) < 3 * sigma), (cf, cc, sigma)
    # not passed trivially: the signal is detected in each, and the MC error is below it
    assert np.all(cc > 3 * sigma), (cc, sigma)
