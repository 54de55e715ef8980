"""Flat-sky harmonic core: geometry, FFTs, spectra, masks, beams, FITS I/O."""

from .fft import backend_name, count_transforms
from .geometry import ARCMIN, FlatSkyGeometry
from .io import atomic_dir, atomic_path, read_map, write_map
from .masks import apodize, fourier_mask, patch_mask, wn
from .random import CorrelatedFieldFactor, correlated_gaussian_harm, gaussian_harm
from .spectra import (
    Binner,
    binned_spectrum,
    check_spectrum,
    gaussian_beam,
    smooth_binned,
    smooth_spectrum,
    spectrum_to_grid,
)

__all__ = [
    "ARCMIN",
    "FlatSkyGeometry",
    "Binner",
    "binned_spectrum",
    "check_spectrum",
    "spectrum_to_grid",
    "smooth_spectrum",
    "smooth_binned",
    "gaussian_beam",
    "apodize",
    "patch_mask",
    "wn",
    "fourier_mask",
    "read_map",
    "write_map",
    "atomic_dir",
    "atomic_path",
    "backend_name",
    "count_transforms",
    "gaussian_harm",
    "correlated_gaussian_harm",
    "CorrelatedFieldFactor",
]
