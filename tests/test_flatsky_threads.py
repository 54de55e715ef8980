"""FFT threads: a worker that sets one thread gets one; the tests run on one thread."""

import multiprocessing as mp
import os

import numpy as np
import pytest

from ksztri_infer.flatsky import fft


def _worker_plans():
    fft.worker_initializer(1)
    from ksztri_infer.flatsky import FlatSkyGeometry

    g = FlatSkyGeometry((512, 512), 1.0)  # large enough for the multi-thread default
    x = np.random.default_rng(0).standard_normal(g.shape)
    g.harm2map(g.map2harm(x))
    return fft.n_threads(), sorted({k[2] for k in fft._PLANS})


def test_worker_initializer_gives_one_fft_thread():
    ctx = mp.get_context("spawn")
    env = os.environ.pop("KSZTRI_FFT_THREADS", None)  # the child must not inherit it
    try:
        with ctx.Pool(1) as pool:
            n, plan_threads = pool.apply(_worker_plans)
    finally:
        if env is not None:
            os.environ["KSZTRI_FFT_THREADS"] = env
    assert n == 1
    assert plan_threads in ([], [1])  # [] with the numpy backend


def test_tests_run_with_one_fft_thread_by_default():
    # tests/conftest.py caps the FFT threads unless the caller chose a number
    assert os.environ.get("KSZTRI_FFT_THREADS")
    assert fft.n_threads() == int(os.environ["KSZTRI_FFT_THREADS"])


def test_worker_initializer_rejects_bad_counts(monkeypatch):
    monkeypatch.setenv("KSZTRI_FFT_THREADS", "1")
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            fft.worker_initializer(bad)
