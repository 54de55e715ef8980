"""Full-sky K / source / lensing normalisations and N0 vs brute-force 3j sums and pytempura.

``docs/sphere.md``, "Full-sky normalisations". The pytempura numbers come from
``tests/data/pytempura_reference.npz`` (made by ``scripts/make_pytempura_reference.py``),
so the comparison runs where pytempura is missing; where it is importable the live
package is checked too.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from sphere_helpers import brute_kernel_sum

from ksztri_infer.sphere import (
    k_n0,
    k_normalisation,
    lensing_normalisation,
    source_normalisation,
)
from ksztri_infer.sphere import normalisation as nm

REF = Path(__file__).parent / "data" / "pytempura_reference.npz"
LMIN, LMAX, LOUT = 20, 200, 60


def _spectra(lmax=LMAX):
    ell = np.arange(lmax + 1, dtype=float)
    l1 = np.maximum(ell, 2.0)
    cmb = 2 * np.pi * 3000.0 * np.exp(-((l1 / 150.0) ** 1.2)) / (l1 * (l1 + 1))
    pk = 2 * np.pi * 2.0 / (l1 * (l1 + 1)) * (1 + 0.1 * np.sin(ell / 7))
    tot_a = cmb + pk + 1e-4 * (1 + ell / 100) ** 2
    tot_b = 1.3 * tot_a * (1 + 0.2 * np.cos(ell / 11))
    return cmb, pk, tot_a, tot_b


def _rng(a, b, lo=LMIN):
    return (a >= lo) & (b >= lo)


def test_k_and_source_normalisations_match_brute_force():
    cmb, pk, ta, tb = _spectra()
    got = k_normalisation(pk, ta, tb, LMIN, LMAX, LOUT)
    ref = brute_kernel_sum(lambda a, b, L: np.where(_rng(a, b), pk[a] / ta[a] * pk[b] / tb[b], 0),
                           LMAX, LMAX, LOUT)
    np.testing.assert_allclose(got * ref, 1.0, rtol=1e-9)
    got = source_normalisation(ta, tb, LMIN, LMAX, LOUT)
    ref = brute_kernel_sum(lambda a, b, L: np.where(_rng(a, b), 0.5 / (ta[a] * tb[b]), 0), LMAX, LMAX, LOUT)
    np.testing.assert_allclose(got * ref, 1.0, rtol=1e-9)


def _f_phi(c, a, b, L):
    cas, la, lb = L * (L + 1.0), a * (a + 1.0), b * (b + 1.0)
    return 0.5 * (cas + la - lb) * c[a] + 0.5 * (cas + lb - la) * c[b]


def test_lensing_normalisation_matches_brute_force():
    cmb, pk, ta, tb = _spectra()
    got = lensing_normalisation(cmb, ta, tb, LMIN, LMAX, LOUT)
    def kern(a, b, L):
        return np.where(_rng(a, b), _f_phi(cmb, a, b, L) ** 2 / (2 * ta[a] * tb[b]), 0)

    ref = brute_kernel_sum(kern, LMAX, LMAX, LOUT)
    assert got[0] == 0
    np.testing.assert_allclose(got[1:] * ref[1:], 1.0, rtol=1e-6)
    # the Casimir-form kernels are the same sum, exact away from the lowest L
    g, f = nm.lensing_kernels(cmb, ta, tb, LMIN, LMAX)
    cas = nm.quadratic_normalisation(g, f, LOUT, LMAX, zero_monopole=True)
    np.testing.assert_allclose(cas[10:] * ref[10:], 1.0, rtol=1e-6)


def test_n0_any_legs_matches_brute_force():
    cmb, pk, ta, tb = _spectra()
    tc, td = 0.9 * ta, 1.1 * tb
    cac, cbd, cad, cbc = ta, tb, 0.5 * ta, 0.7 * tb
    got = k_n0(pk, (ta, tb, tc, td), LMIN, LMAX, LOUT, spectra={"ac": cac, "bd": cbd, "ad": cad, "bc": cbc})
    u = np.sqrt(pk)
    wa, wb, wc, wd = (u / t for t in (ta, tb, tc, td))

    def cov(a, b, L):
        direct = wc[a] * wd[b] * cac[a] * cbd[b]
        cross = wc[b] * wd[a] * cad[a] * cbc[b]
        return np.where(_rng(a, b), wa[a] * wb[b] * (direct + cross), 0)

    nab = k_normalisation(pk, ta, tb, LMIN, LMAX, LOUT)
    ncd = k_normalisation(pk, tc, td, LMIN, LMAX, LOUT)
    ref = nab * ncd * brute_kernel_sum(cov, LMAX, LMAX, LOUT)
    np.testing.assert_allclose(got, ref, rtol=1e-9)


def test_n0_identical_legs_is_twice_the_normalisation():
    cmb, pk, ta, _ = _spectra()
    n = k_normalisation(pk, ta, None, LMIN, LMAX, LOUT)
    np.testing.assert_allclose(k_n0(pk, ta, LMIN, LMAX, LOUT), 2 * n, rtol=1e-12)
    with pytest.raises(ValueError, match="spectra"):
        k_n0(pk, (ta, 2 * ta, ta, ta), LMIN, LMAX, LOUT)


def _table():
    d = np.load(REF, allow_pickle=False)
    return {k: d[k] for k in d.files}


def _compare_with_table(t, ours_k, ours_n0, ours_src, ours_phi):
    L = slice(2, int(t["Lmax"]) + 1)
    u2 = t["cl_pksz"][: int(t["Lmax"]) + 1]
    src_prof = t["src_profile"][: int(t["Lmax"]) + 1] / u2  # pytempura's profile factor u_L² removed
    np.testing.assert_allclose(ours_k[L], 0.5 * src_prof[L], rtol=5e-3)
    np.testing.assert_allclose(ours_n0[L], src_prof[L], rtol=5e-3)
    np.testing.assert_allclose(ours_src[L], t["src_plain"][L], rtol=5e-3)
    np.testing.assert_allclose(ours_phi[L], t["tt_phi"][L], rtol=5e-3)


def test_agrees_with_pytempura_reference_table():
    t = _table()
    prov = json.loads(str(t["provenance"]))
    assert prov["script"] == "scripts/make_pytempura_reference.py" and prov["pytempura_version"]
    lmin, lmax, lout = int(t["lmin"]), int(t["lmax"]), int(t["Lmax"])
    assert (lmin, lmax, lout) == (3000, 4000, 500)
    ctot, pk = t["cl_tot"], t["cl_pksz"]
    _compare_with_table(t, k_normalisation(pk, ctot, None, lmin, lmax, lout),
                        k_n0(pk, ctot, lmin, lmax, lout),
                        source_normalisation(ctot, None, lmin, lmax, lout),
                        lensing_normalisation(t["cl_grad"], ctot, None, lmin, lmax, lout))
    # the comparison can fail: a 1% change of the filter is seen
    with pytest.raises(AssertionError):
        _compare_with_table(t, k_normalisation(pk, 1.01 * ctot, None, lmin, lmax, lout),
                            k_n0(pk, ctot, lmin, lmax, lout),
                            source_normalisation(ctot, None, lmin, lmax, lout),
                            lensing_normalisation(t["cl_grad"], ctot, None, lmin, lmax, lout))


def test_agrees_with_live_pytempura():
    pytempura = pytest.importorskip("pytempura")
    cmb, pk, ta, _ = _spectra(600)
    lmin, lmax, lout = 300, 600, 150
    u = np.sqrt(pk)
    ucl, tcl = {"TT": cmb}, {"TT": ta}
    src = pytempura.get_norms(["src"], ucl, ucl, tcl, lmin, lmax, k_ellmax=lmax, profile=u)["src"]
    phi = pytempura.get_norms(["TT"], ucl, ucl, tcl, lmin, lmax, k_ellmax=lout)["TT"][0]
    L = slice(2, lout + 1)
    np.testing.assert_allclose(k_normalisation(pk, ta, None, lmin, lmax, lout)[L],
                               0.5 * src[L] / pk[L], rtol=5e-3)
    np.testing.assert_allclose(lensing_normalisation(cmb, ta, None, lmin, lmax, lout)[L], phi[L], rtol=5e-3)


@pytest.mark.slow
def test_reference_table_is_reproduced_by_live_pytempura(tmp_path):
    pytest.importorskip("pytempura")
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_ref", Path(__file__).parents[1] / "scripts" / "make_pytempura_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "ref.npz"
    assert mod.main(["--out", str(out)]) == 0
    new, old = np.load(out, allow_pickle=False), _table()
    for k in ("cl_tot", "cl_grad", "cl_pksz", "src_profile", "src_plain", "tt_phi"):
        np.testing.assert_allclose(new[k], old[k], rtol=1e-10)


def test_bad_inputs():
    cmb, pk, ta, _ = _spectra()
    with pytest.raises(ValueError, match="lmin must be < lmax"):
        k_normalisation(pk, ta, None, 200, 100, 50)
    with pytest.raises(ValueError, match="needs ℓ up to"):
        k_normalisation(pk[:100], ta, None, 20, 200, 50)
    with pytest.raises(ValueError, match="cl_tot_a must be > 0"):
        k_normalisation(pk, -ta, None, 20, 200, 50)
    with pytest.raises(ValueError, match="Lmax"):
        lensing_normalisation(cmb, ta, None, 20, 200, 0)
    with pytest.raises(ValueError, match="cl_pksz is zero"):
        k_normalisation(0 * pk, ta, None, 20, 200, 50)


def test_lensing_n0_any_legs_matches_brute_force():
    cmb, pk, ta, tb = _spectra()
    tc, td = 0.9 * ta, 1.1 * tb
    sp = {"ac": ta, "bd": tb, "ad": 0.5 * ta, "bc": 0.7 * tb}
    got = nm.lensing_n0(cmb, (ta, tb, tc, td), LMIN, LMAX, LOUT, sp)

    def cov(a, b, L):
        f2 = _f_phi(cmb, a, b, L) ** 2
        direct = sp["ac"][a] * sp["bd"][b] / (ta[a] * tc[a] * tb[b] * td[b])
        cross = sp["ad"][a] * sp["bc"][b] / (ta[a] * td[a] * tb[b] * tc[b])
        return np.where(_rng(a, b), f2 * (direct + cross) / 4, 0)

    nab = lensing_normalisation(cmb, ta, tb, LMIN, LMAX, LOUT)
    ncd = lensing_normalisation(cmb, tc, td, LMIN, LMAX, LOUT)
    ref = nab * ncd * brute_kernel_sum(cov, LMAX, LMAX, LOUT)
    assert got[0] == 0
    np.testing.assert_allclose(got[1:], ref[1:], rtol=1e-6)
    # identical legs with the filters' own spectra: N0 = N
    same = nm.lensing_n0(cmb, (ta,) * 4, LMIN, LMAX, LOUT, dict.fromkeys(sp, ta))
    n_same = lensing_normalisation(cmb, ta, None, LMIN, LMAX, LOUT)
    np.testing.assert_allclose(same[1:], n_same[1:], rtol=1e-10)
