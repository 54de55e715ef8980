"""Shared fixtures for the tests; analytic spectra live in spectra_helpers.py."""

import os

# One FFT thread per test process unless the caller says otherwise: the Monte-Carlo tests
# must not oversubscribe the few cores of a CI machine (set before any ksztri import).
os.environ.setdefault("KSZTRI_FFT_THREADS", "1")
# cobaya runs in the test process alone: without this it imports mpi4py, which fails where
# mpi4py is installed without an MPI library (the 2-rank test runs its own mpiexec).
os.environ.setdefault("COBAYA_NOMPI", "1")

import numpy as np
import pytest

from ksztri_infer.flatsky import FlatSkyGeometry


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def geom256():
    return FlatSkyGeometry((256, 256), 1.0)
