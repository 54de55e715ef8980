"""The simulator on the sphere: ``geometry.kind: car`` (``docs/sphere.md``, "Simulator on the sphere").

:class:`SphereSkySimulator` is :class:`~ksztri_infer.sky.draw.SkySimulator` on a CAR
geometry of the curved-sky backend (:class:`ksztri_infer.sphere.CarGeometry`, full sky or
a band of dec and RA; alms in healpy ordering to ``lmax``). ``SkySimulator(cfg)`` returns
one when the config says ``geometry.kind: car``. The sky model, the models of every
component, the named random streams, the splits (independent noise per split, one map
for the shared-split Planck channels), the beams and the outputs are the flat
simulator's; what is built in pixels is built on the sphere (:mod:`.sphere_fields`):

* lensed CMB: T̃ and φ drawn to ``lmax``, remapped on the sphere (geodesic deflection,
  T̃ evaluated at the source positions by a non-uniform SHT: no interpolation error);
* patchy kSZ: g √(1 + τ) on the CAR pixels with a known τ (:func:`.ksz.patchy_ksz`, the
  same code as on the grid); late kSZ and clustered CIB: Gaussian alms of the backend;
* tSZ clusters and radio / dusty sources: Poisson numbers ∝ ``footprint_area_sr``,
  positions uniform on the sphere, transformed as deltas at their pixel centres;
* noise: white in pixels + harmonic 1/f, over √h of a hit map on the CAR pixels.

Components built in pixels (lensed CMB, patchy kSZ, clusters, sources) are zero outside
the footprint; their beam convolution is harmonic, so within a few beam widths of a
footprint edge the maps see that zero — the apodized mask's taper covers it.
"""

from __future__ import annotations

import numpy as np

from . import sphere_fields as sf
from .draw import SkySimulator
from .ksz import patchy_ksz
from .random import stream
from .realization import SkyFields

__all__ = ["SphereSkySimulator"]

#: components whose harmonic field is the transform of a map zero outside the footprint
_PIXEL_BUILT = ("patchy_ksz", "tsz", "radio", "dusty")


class SphereSkySimulator(SkySimulator):
    """:class:`SkySimulator` on a CAR geometry of the sphere (module doc). Harmonic arrays
    are alms (healpy ordering, ``lmax`` = the config's), maps (ny, nx) CAR arrays in μK."""

    backend = "car"

    def _make_geometry(self):
        """The backend's footprint (``CarGeometry.from_footprint``: the pixels of the full-sky
        Fejer-1 grid whose centres lie in the ranges; RA wraps through 0° when ra1 < ra0)."""
        from ..config import ConfigError
        from ..sphere import CarGeometry

        g = self.cfg.geometry
        rng = {k: None if getattr(g, k) is None else [float(v) for v in getattr(g, k)]
               for k in ("dec_range_deg", "ra_range_deg")}
        try:
            return CarGeometry.from_footprint(g.res_arcmin, lmax=int(self.cfg.lmax), **rng)
        except ValueError as exc:
            raise ConfigError(f"config key geometry: {exc}") from exc

    @property
    def sky_area_sr(self) -> float:
        return float(self.geometry.footprint_area_sr)

    def map_wcs(self):
        return self.geometry.wcs

    def written_geometry(self):
        return self.geometry

    def fourier_mask(self):
        return None  # refused by the config checks on car (the analysis applies it)

    def geometry_truth(self) -> dict:
        g, c = self.geometry, self.cfg.geometry
        return {"kind": "car", "shape": [int(n) for n in g.shape], "res_arcmin": c.res_arcmin,
                "dec_range_deg": c.dec_range_deg and list(c.dec_range_deg),
                "ra_range_deg": c.ra_range_deg and list(c.ra_range_deg),
                "area_sr": self.sky_area_sr, "fsky": self.sky_area_sr / (4 * np.pi),
                "lmax": self.lmax, "wcs": dict(g.wcs.to_header()), "projection": "CAR",
                "alm_ordering": "healpy"}

    def measured_scale(self, name: str) -> float:
        """1/f_sky for the components built in pixels (their alms are those of a field zero
        outside the footprint, whose power is ≈ f_sky C_ℓ), 1 for full-sky Gaussian alms."""
        built = name in _PIXEL_BUILT or (name == "cmb" and self.cfg.components.cmb.lensed)
        return 4 * np.pi / self.sky_area_sr if built else 1.0

    def draw_fields(self, seed: int, active=None, keep_parts: bool = False) -> SkyFields:
        """Frequency-independent fields and catalogues of one sky (alms, unbeamed)."""
        g = self.geometry
        comp = self.cfg.components
        on = self.active_components() if active is None else active
        parts, info, kw = {}, {}, {}
        bb = np.zeros(g.hshape, complex)
        if "cmb" in on:
            parts["cmb"] = sf.lensed_cmb(g, stream(seed, "cmb", "unlensed"), stream(seed, "cmb", "phi"),
                                         self.spectra, lensed=comp.cmb.lensed)
        if "patchy_ksz" in on:
            h, kw["tau"], clipped = patchy_ksz(g, self.cl_pksz, self.cl_tautau,
                                               stream(seed, "patchy_ksz", "g"),
                                               stream(seed, "patchy_ksz", "tau"))
            parts["patchy_ksz"] = h
            info["patchy_ksz_clipped_fraction"] = clipped
        if "late_ksz" in on:
            parts["late_ksz"] = g.gaussian_harm(self.cl_late, stream(seed, "late_ksz"), "late_ksz")
        for h in parts.values():
            bb += h
        if not keep_parts:
            parts = {}
        if "tsz" in on:
            cat = sf.draw_clusters(self.clusters, g, stream(seed, "tsz"))
            kw["clusters"] = cat
            kw["y"] = sf.paint_y(g, cat, comp.tsz.bin_width)
            info["n_clusters"] = len(cat)
        if "cib_clustered" in on:
            kw["cib"] = g.gaussian_harm(self.cl_cib, stream(seed, "cib_clustered"), "cib")
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if name in on:
                kw[name] = sf.draw_sources(pop, g, stream(seed, name))
                info[f"n_{name}"] = len(kw[name])
        return SkyFields(bb=bb, parts=parts, info=info, **kw)

    def paint_sources(self, cat, flux_jy, nu_ghz: float) -> np.ndarray:
        return sf.paint_points(self.geometry, cat.pix, flux_jy, nu_ghz)

    def paint_injected(self, nu_ghz: float) -> np.ndarray:
        """Alms of the injected sources (``y_arcmin``/``x_arcmin``: CAR pixel coordinates ×
        res from the first-pixel corner, as on the flat patch)."""
        pix, flux = self.injected_fluxes(nu_ghz)
        return sf.paint_points(self.geometry, pix, flux, nu_ghz)

    def beamed_map(self, sky_harm: np.ndarray, channel) -> np.ndarray:
        g = self.geometry
        return g.harm2map(g.filter_harm(sky_harm, self.beam(channel)))

    def noise(self, seed: int, channel, split: int, hits=None, nl2d=None) -> np.ndarray:
        """Noise map of one split (:func:`.sphere_fields.noise_map`; shared-split channels:
        the stream of split 0). ``nl2d`` is unused on the sphere."""
        k = 0 if channel.shared_splits else int(split)
        nl = channel.noise_spectrum(self.lmax, self.n_splits, per_split=True)
        white = sf.white_level(channel.split_noise_uk_arcmin(self.n_splits))
        h = hits if channel.inhomogeneous and hits is not None else None
        return sf.noise_map(self.geometry, nl, white, stream(seed, "noise", channel.name, k), hits=h)

    def noise_grid(self, channel):
        return None

    def hits(self, seed: int):
        inst = self.cfg.instrument
        if not inst.inhomogeneous_noise or not any(c.inhomogeneous for c in self.instrument.channels):
            return None
        return sf.hit_map(self.geometry, stream(seed, "hits"), inst.hit_scatter, inst.hit_ell_scale)

    def mask(self) -> np.ndarray:
        """The apodized analysis mask (:func:`ksztri_infer.sphere.simtools.analysis_mask`):
        footprint edges, ``mask.holes`` ([y_arcmin, x_arcmin, r_arcmin] in pixel coordinates
        as the injected sources) and the optional Galactic cut."""
        from ..sphere.simtools import ARCMIN, analysis_mask

        m = self.cfg.mask
        holes = []
        for hy, hx, r in m.holes:
            dec, ra = sf.radec_of(self.geometry, hy, hx)
            holes.append((float(dec), float(ra), r * ARCMIN))
        return analysis_mask(self.geometry.shape, self.geometry.wcs, m.apod_arcmin, m.edge_arcmin,
                             holes, m.galactic_cut_deg)
