"""The curved-sky harmonic backend: pixell CAR maps, ducc0 spherical-harmonic transforms.

See ``docs/sphere.md``. Implements :class:`ksztri_infer.harmonic.HarmonicBackend` for
maps on the sphere (full sky or a band of declination and right ascension), with alms in
healpy ordering and the quadratic estimators' normalisations and N0 from the exact
full-sky (Wigner-3j) expressions, evaluated by Gauss–Legendre quadrature.
"""

from .geometry import CarGeometry

__all__ = ["CarGeometry"]
