"""The non-Gaussian covariance of a forecast (``--nongaussian-cov``): every bad matrix is
one error naming the file, before any work; a non-finite σ is an error, not a null."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ksztri_infer.forecast.covariance import check_nongaussian_cov, read_nongaussian_cov
from ksztri_infer.forecast.experiment import experiment_from_dict, get_experiment
from ksztri_infer.forecast.fisher import require_finite_sigma, run_forecast
from ksztri_infer.readers import InputError

N = 4


def _npy(path, m):
    np.save(path, m)
    return path


@pytest.mark.parametrize("case, match", [
    ("missing", "does not exist"),
    ("truncated", "not a readable array"),
    ("shape", r"must be a \(4, 4\) matrix"),
    ("vector", r"got shape \(4,\)"),
    ("nan", "non-finite"),
    ("asymmetric", "not symmetric"),
    ("negative_definite", "not positive semi-definite"),
    ("indefinite", "not positive semi-definite"),
    ("json_broken", "valid JSON"),
    ("json_no_cov", "'cov' matrix"),
    ("json_words", "not a matrix of numbers"),
])
def test_bad_matrices_name_the_file(tmp_path, case, match):
    p = tmp_path / "ng.npy"
    if case == "truncated":
        raw = _npy(p, np.eye(N)).read_bytes()
        p.write_bytes(raw[: len(raw) // 2])
    elif case != "missing" and not case.startswith("json"):
        m = {"shape": np.eye(N + 1), "vector": np.ones(N), "nan": np.diag([1.0, np.nan, 1.0, 1.0]),
             "asymmetric": np.triu(np.ones((N, N))), "negative_definite": -np.eye(N),
             "indefinite": np.diag([1.0, 1.0, 1.0, -0.5])}[case]
        _npy(p, m)
    elif case.startswith("json"):
        p = tmp_path / "ng.json"
        p.write_text({"json_broken": '{"cov": [1', "json_no_cov": json.dumps({"c": 1}),
                      "json_words": json.dumps({"cov": [["a", "b"]]})}[case])
    with pytest.raises(InputError, match=match) as exc:
        read_nongaussian_cov(p, N)
    assert str(p) in str(exc.value)


def test_good_matrices_are_returned_unchanged(tmp_path):
    rng = np.random.default_rng(3)
    a = rng.standard_normal((N, 2))
    for m in (np.zeros((N, N)), a @ a.T, np.eye(N) * 1e-14):  # PSD, rank-deficient, tiny
        np.testing.assert_array_equal(read_nongaussian_cov(_npy(tmp_path / "m.npy", m), N), m)
        (tmp_path / "m.json").write_text(json.dumps({"cov": m.tolist()}))
        np.testing.assert_array_equal(read_nongaussian_cov(tmp_path / "m.json", N), m)


def test_run_forecast_refuses_a_negative_matrix_before_any_work():
    e = get_experiment("so_baseline")
    nb = len(e.L_edges) - 1
    with pytest.raises(InputError, match="positive semi-definite"):
        run_forecast(e, nongaussian_cov=-np.eye(nb))
    with pytest.raises(InputError, match="matrix"):
        check_nongaussian_cov(np.eye(nb + 1), nb)


def test_non_finite_sigma_is_an_error():
    e = experiment_from_dict({"base": "so_baseline"})
    with pytest.raises(ValueError, match=r"σ\(A_late\) not finite.*singular"):
        require_finite_sigma(e, {"A_kSZ": 1.0, "A_late": float("inf")}, {"sigma_A_kSZ": 1.0})
    with pytest.raises(ValueError, match="sigma_dz_kk_only not finite"):
        require_finite_sigma(e, {"A_kSZ": 1.0}, {"sigma_dz_kk_only": float("nan")})
    require_finite_sigma(e, {"A_kSZ": 1.0}, {"sigma_A_kSZ": 1.0, "tau_sigma_used": 0.007})
