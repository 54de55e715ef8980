"""The simulation-calibrated default (``amber``): exact scaling of the bin-mean, the
fiducial unchanged, conventions of the durations, presets by name, shipped-file lookup."""

from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest

from ksztri_infer.theory.calibration import SCALING_PRESETS
from ksztri_infer.theory.sensitivity import log_derivatives
from ksztri_infer.theory.templates import (
    GRID_FILES,
    TEMPLATES_DIR,
    KSZTemplateModel,
    default_template_path,
)

FAST = {"L_edges": [20.0, 60.0, 200.0, 600.0], "n_z": 64, "n_sub": 3}


@pytest.fixture(scope="module")
def models():
    return KSZTemplateModel(FAST), KSZTemplateModel(dict(FAST, pksz={"model": "spt"}))


def test_bin_mean_follows_the_amber_power_law_exactly(models):
    amber, _ = models
    pre = SCALING_PRESETS["amber_spt24"]
    assert pre["dz_convention"] == "05-95" and "AMBER" in pre["source"]
    r = log_derivatives(amber, 8.0, 4.0)
    # the mean of ln C over the bins is the power law by construction (finite differences)
    assert np.mean(r["dlnCKK_dlndz"]) == pytest.approx(pre["alpha_dz"], abs=2e-3)
    assert np.mean(r["dlnCKK_dlnz_mid"]) == pytest.approx(pre["alpha_zmid"], abs=2e-3)
    # a 10–90 duration axis gives the same log-derivative (conventions differ by a factor)
    a1090 = KSZTemplateModel(dict(FAST, dz_convention="10-90"))
    r2 = log_derivatives(a1090, 8.0, 4.0 / 1.3401)
    assert np.allclose(r2["dlnCKK_dlndz"], r["dlnCKK_dlndz"], atol=5e-3)
    # and the same history gives the same C^KK whatever the axis convention
    c1 = amber.clkk_reion(8.0, 4.0)
    c2 = a1090.clkk_reion(8.0, 4.0 * np.arctanh(0.8) / np.arctanh(0.9))
    np.testing.assert_allclose(c1, c2, rtol=1e-10)


def test_fiducial_unchanged_and_alternatives_differ(models):
    amber, spt = models
    fid = amber.fiducial
    assert fid["dz"] == pytest.approx(2.1 * np.arctanh(0.9) / np.arctanh(0.8))
    np.testing.assert_allclose(amber.clkk_reion(**fid), spt.clkk_reion(**fid), rtol=1e-10)
    # unbinned and binned paths agree on the rescaling
    Lc = amber.L_centers
    np.testing.assert_allclose(amber.clkk_at(Lc, 8.0, 4.0) / spt.clkk_at(Lc, 8.0, 4.0),
                               amber.amplitude_factor(8.0, 4.0), rtol=1e-10)
    # velocity dilution only: no Δz response
    assert np.all(np.abs(log_derivatives(spt, 8.0, 4.0)["dlnCKK_dlndz"]) < 0.2)
    # overriding the exponents
    m = KSZTemplateModel(dict(FAST, pksz={"alpha_dz": 1.0, "alpha_zmid": 0.0}))
    r = log_derivatives(m, 8.0, 4.0)
    assert np.mean(r["dlnCKK_dlndz"]) == pytest.approx(1.0, abs=2e-3)
    assert "overridden" in m.describe()["scaling"]["name"]


def test_templates_dir_from_importlib_resources():
    assert Path(str(files("ksztri_infer.templates"))) == TEMPLATES_DIR
    for name in GRID_FILES.values():
        assert default_template_path(name).is_file()
    with pytest.raises(ValueError, match="not found"):
        default_template_path("nope.npz")
