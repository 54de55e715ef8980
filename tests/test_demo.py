"""ksztri demo: the injection's C^KK bookkeeping and the CLI's argument checks.

(The whole demo runs as `ksztri demo --fast` in .ci/run, outside the unit tests.)
"""

import numpy as np
import pytest

from ksztri_infer.biases.pipeline import filter_pksz
from ksztri_infer.commands.demo_run import TAU_RMS, _injection_files, format_summary
from ksztri_infer.sky.schema import read_cl_file
from ksztri_infer.theory.templates import fiducial_template


def test_injection_gives_amplitude_times_fiducial(tmp_path):
    over, b = _injection_files(tmp_path, 300.0, 8000)
    pk = over["components"]["patchy_ksz"]
    cl_pksz = read_cl_file(pk["cl_file"], "pksz")
    cl_tt = read_cl_file(pk["tautau"]["cl_file"], "tt")
    u2 = filter_pksz("fiducial", 8000)
    # the sky's patchy power is b × the filter's (so K̂ = b τ) ...
    sel = slice(3000, 4001)
    np.testing.assert_allclose(cl_pksz[sel] / u2[sel], b, rtol=1e-12)
    # ... and b² C^ττ is 300 × the fiducial C^KK
    L = np.arange(10, 1000)
    np.testing.assert_allclose(b**2 * cl_tt[L], 300.0 * fiducial_template().at(L.astype(float)), rtol=1e-10)
    # with τ small: rms τ = TAU_RMS
    ell = np.arange(cl_tt.size)
    assert np.sqrt(np.sum((2 * ell + 1) / (4 * np.pi) * cl_tt)) == pytest.approx(TAU_RMS, rel=1e-6)
    # the simulator's rescaling to d3000 leaves the file's spectrum as it is
    assert pk["d3000"] == pytest.approx(cl_pksz[3000] * 3000 * 3001 / (2 * np.pi), rel=1e-12)


def test_summary_and_bad_injection(capsys):
    from ksztri_infer.cli import main

    res = {
        "fast": True,
        "out": "x",
        "elapsed_s": 1.0,
        "L_centers": [10.0],
        "clkk": [1e-3],
        "clkk_err": [2e-3],
        "amplitude_fit": {"value": 3.0, "sigma": 1.0},
        "injection": 0.0,
        "A_kSZ_upper_95": 5.0,
        "converged": True,
        "pksz_power_boost": None,
        "report": "x/report.md",
    }
    text = format_summary(res)
    assert "A_kSZ < 5.0 at 95%" in text and "3.0 ± 1.0" in text
    assert main(["demo", "--injection", "-1", "--out", "never"]) == 2
    assert "--injection" in capsys.readouterr().err
