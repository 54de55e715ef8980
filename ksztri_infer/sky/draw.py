"""The simulator's in-memory draw: models built once, one sky per call, no file written.

Sky model (all maps in μK_CMB, band centres, Gaussian beams):

    T_ν^{split k} = B_ν * [ CMB_lensed + kSZ_patchy + kSZ_late
                            + T_CMB f_tSZ(ν) y + f_CIB(ν) CIB_clustered
                            + radio_ν + dusty_ν + injected_ν ] + noise_{ν,k}

* every component is drawn on the periodic grid of the patch and band-limited to
  |l| ≤ ``lmax``; noise is white to the pixel scale (``geometry.kind: car``: the same
  sky on the sphere, :mod:`.sphere_draw`);
* splits: independent noise per split for ground-based channels (coadd level ×
  sqrt(n_splits)); one map in every split for Planck channels (``shared_splits``);
* the Fourier-mode mask is applied only with ``output.apply_fourier_mask``.

Randomness: ``stream(seed, *names)`` per component / channel / split (``cmb unlensed``,
``cmb phi``, ``patchy_ksz g``, ``patchy_ksz tau``, ``late_ksz``, ``tsz``, ``cib_clustered``,
``radio``, ``dusty``, ``hits``, ``noise <channel> <split>``), so a draw does not depend on
which components or channels are drawn with it. See ``docs/simulator.md``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..config import ConfigError
from ..flatsky import FlatSkyGeometry, fourier_mask, gaussian_beam, patch_mask, spectrum_to_grid
from ..instruments import get_instrument
from ..seds import T_CMB, mbb_flux_ratio, radio_flux_ratio, tsz_sed
from . import cmb as cmb_mod
from .ksz import cltautau_model, late_ksz_spectrum, patchy_ksz, pksz_spectrum
from .noise import hit_map, noise_grid, noise_map
from .populations import build_populations
from .random import gaussian_harm, stream
from .realization import COMPONENTS, SkyFields, SkyRealization
from .schema import geometry_kind, load_config, read_cl_file
from .sources import paint_point_sources
from .tsz import paint_y

__all__ = ["SkySimulator", "SkyRealization", "SkyFields", "COMPONENTS"]


class SkySimulator:
    """Builds every model from a validated config once; draws skies from it on demand.

    ``draw(seed)`` returns one :class:`SkyRealization` in memory (no file written; cheap to
    call repeatedly: the models, spectra and beams are built here, once); ``run(out_dir)``
    draws one sky and writes it (:func:`ksztri_infer.sky.writer.write_sky`).
    """

    #: the backend of the maps (FITS card ``KSZBACK``): ``geometry.kind`` of the config
    backend = "flat"

    def __new__(cls, cfg=None):
        """``SkySimulator(cfg)`` with ``geometry.kind: car`` builds the simulator on the
        sphere (:class:`~ksztri_infer.sky.sphere_draw.SphereSkySimulator`)."""
        if cls is SkySimulator and geometry_kind(cfg) == "car":
            from .sphere_draw import SphereSkySimulator

            return super().__new__(SphereSkySimulator)
        return super().__new__(cls)

    def __init__(self, cfg=None):
        #: the validated config (a frozen ``SkyConfig``, :func:`~ksztri_infer.sky.schema.load_config`)
        self.cfg = load_config(cfg)
        c = self.cfg
        self.geometry = self._make_geometry()
        self.lmax = int(c.lmax)
        inst = get_instrument(c.instrument.preset)
        if c.instrument.channels is not None:
            inst = inst.select(c.instrument.channels)
        inst = inst.with_overrides(c.instrument.overrides)
        self.instrument = inst
        self.n_splits = int(c.instrument.n_splits or inst.n_splits)
        comp = c.components
        ell = np.arange(self.lmax + 1)
        self.ell = ell
        # --- models (fail here, before any work)
        try:
            self.spectra = cmb_mod.cmb_spectra(comp.cmb.spectra_file)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"config key components.cmb.spectra_file: {exc}") from exc
        pk = comp.patchy_ksz
        if pk.cl_file:
            raw = read_cl_file(pk.cl_file, "components.patchy_ksz.cl_file")
            raw = np.pad(raw, (0, max(0, self.lmax + 1 - raw.size)))[: self.lmax + 1]
            d = raw[3000] * 3000 * 3001 / (2 * np.pi) if raw.size > 3000 else 0
            if d <= 0:
                raise ConfigError("config key components.patchy_ksz.cl_file: C_3000 must be > 0")
            self.cl_pksz = raw * pk.d3000 / d
        else:
            self.cl_pksz = pksz_spectrum(self.lmax, pk.d3000, pk.l_peak, pk.rise, pk.fall)
        tt = pk.tautau
        if tt.cl_file:
            raw = read_cl_file(tt.cl_file, "components.patchy_ksz.tautau.cl_file")
            self.cl_tautau = np.pad(raw, (0, max(0, self.lmax + 1 - raw.size)))[: self.lmax + 1]
        else:
            self.cl_tautau = cltautau_model(self.lmax, tt.amplitude, tt.l_c, tt.slope)
        lk = comp.late_ksz
        self.cl_late = late_ksz_spectrum(self.lmax, lk.d3000, lk.slope)
        pops = build_populations(c)
        self.populations = pops
        self.clusters, self.radio, self.dusty = pops.clusters, pops.radio, pops.dusty
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if getattr(comp, name).enabled and pop.mean_number(self.sky_area_sr) > 3e7:
                raise ConfigError(f"config key components.{name}.s_min_mjy: "
                                  f"{pop.mean_number(self.sky_area_sr):.3g} sources expected")
        self.cl_cib = pops.cib.cl(self.lmax)

    # ------------------------------------------------------------------ helpers
    def _make_geometry(self):
        return FlatSkyGeometry(tuple(self.cfg.geometry.shape), self.cfg.geometry.res_arcmin)

    @property
    def sky_area_sr(self) -> float:
        """Solid angle (sr) the sources are drawn on: the patch (flat), the footprint (sphere)."""
        return self.geometry.area

    def map_wcs(self):
        """The WCS written into the FITS headers (flat: CAR centred on ra0/dec0)."""
        return self.geometry.make_wcs(self.cfg.geometry.ra0_deg, self.cfg.geometry.dec0_deg)

    def geometry_truth(self) -> dict:
        """The ``geometry`` block of ``truth.json``."""
        g, c = self.geometry, self.cfg.geometry
        return {"kind": "flat", "shape": list(g.shape), "res_arcmin": g.res_arcmin, "area_sr": g.area,
                "lmax": self.lmax, "ra0_deg": c.ra0_deg, "dec0_deg": c.dec0_deg, "projection": "CAR"}

    def measured_scale(self, name: str) -> float:
        return 1.0  # the factor of truth.json's measured spectrum of component ``name``

    def cl_y_ell(self) -> np.ndarray:
        """Expected Poisson C_ℓ^yy of the cluster population, ℓ-indexed (cached)."""
        if getattr(self, "_cl_y", None) is None:
            self._cl_y = self.clusters.cl_y_ell(self.lmax, nodes=400)
        return self._cl_y

    def enabled(self, name: str) -> bool:
        """Whether the config switches component ``name`` on (see :data:`COMPONENTS`)."""
        if name == "noise":
            return True
        if name == "point_sources":
            return bool(self.cfg.components.point_sources)
        return bool(getattr(self.cfg.components, name).enabled)

    def active_components(self, components=None) -> frozenset:
        """The components a draw includes.

        ``None``: those the config enables (and the noise); a mapping ``{name: bool}``:
        the config's choice with these names switched on or off; any other collection of
        names: exactly those. Names are those of :data:`COMPONENTS`.
        """
        if components is None:
            return frozenset(n for n in COMPONENTS if self.enabled(n))
        names = list(components)
        bad = [n for n in names if n not in COMPONENTS]
        if bad:
            raise ValueError(f"unknown component(s) {bad}; choose from {list(COMPONENTS)}")
        if isinstance(components, Mapping):
            on = {n for n in COMPONENTS if self.enabled(n)}
            on |= {n for n, v in components.items() if v}
            on -= {n for n, v in components.items() if not v}
        else:
            on = set(names)
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if name in on and not self.enabled(name) and pop.mean_number(self.sky_area_sr) > 3e7:
                raise ValueError(f"components.{name}: {pop.mean_number(self.sky_area_sr):.3g} "
                                 "sources expected")
        return frozenset(on)

    def beam(self, channel) -> np.ndarray:
        return gaussian_beam(channel.fwhm_arcmin, self.lmax)

    def seed(self, seed=None) -> int:
        return int(self.cfg.seed if seed is None else seed)

    def expected_spectra(self, channel) -> dict:
        """Injected (unbeamed) sky spectra at ``channel`` (μK², ℓ-indexed) and split noise."""
        nu = channel.freq_ghz
        out = {}
        if self.enabled("cmb"):
            key = "tt_lensed" if self.cfg.components.cmb.lensed else "tt_unlensed"
            cl = np.zeros(self.lmax + 1)
            src = self.spectra[key][: self.lmax + 1]
            cl[: src.size] = src
            out["cmb"] = cl
        if self.enabled("patchy_ksz"):
            out["patchy_ksz"] = self.cl_pksz.copy()
        if self.enabled("late_ksz"):
            out["late_ksz"] = self.cl_late.copy()
        if self.enabled("tsz"):
            out["tsz"] = self.cl_y_ell() * (T_CMB * 1e6 * float(tsz_sed(nu))) ** 2
        if self.enabled("cib_clustered"):
            out["cib_clustered"] = self.cl_cib * self.populations.cib.sed(nu) ** 2
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if self.enabled(name):
                cl = np.full(self.lmax + 1, pop.cl_uk(nu))
                cl[0] = 0.0
                out[name] = cl
        out["noise_split"] = channel.noise_spectrum(self.lmax, self.n_splits, per_split=True)
        return out

    # ---------------------------------------------------------------- drawing
    def draw(self, seed: int | None = None, channels=None, components=None, *,
             keep_components: bool = False) -> SkyRealization:
        """One sky in memory: the maps ``ksztri simulate`` would write for ``seed``, unwritten.

        ``seed``: the config seed when ``None``. ``channels``: names of a subset of the
        instrument's channels (default all). ``components``: see
        :meth:`active_components` (e.g. ``{"tsz": False}`` draws the same sky without tSZ,
        ``{"noise": False}`` without noise). Every component, channel and split has its own
        named random stream, so switching a component off or selecting channels changes
        nothing else: the same seed gives the same CMB, noise and other components.
        ``keep_components`` also returns every component's unbeamed harmonic map per
        channel (memory: one half-plane array per component and channel).
        """
        seed = self._check_seed(seed)
        chans = self._channels(channels)
        active = self.active_components(components)
        fields = self.draw_fields(seed, active, keep_parts=keep_components)
        hits = self.hits(seed) if "noise" in active else None
        fmask = self.fourier_mask()
        maps, comps = {}, {}
        for ch in chans:
            parts = {} if keep_components else None
            ms = self.channel_maps(fields, ch, seed, hits, fmask, active, parts)
            for m in ms:
                m.setflags(write=False)
            maps[ch.name] = tuple(ms)
            if keep_components:
                comps[ch.name] = {**fields.parts, **parts}
        return SkyRealization(seed=seed, geometry=self.written_geometry(), lmax=self.lmax,
                              n_splits=self.n_splits, channels=tuple(chans), components=active,
                              maps=maps, fields=fields, channel_components=comps, hits=hits,
                              fourier_mask_applied=fmask is not None)

    def _check_seed(self, seed) -> int:
        seed = self.cfg.seed if seed is None else seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        return int(seed)

    def _channels(self, channels) -> list:
        if channels is None:
            return list(self.instrument.channels)
        if isinstance(channels, str):
            channels = [channels]
        names = self.instrument.channel_names
        bad = [c for c in channels if c not in names]
        if bad:
            raise ValueError(f"unknown channel(s) {bad}; the instrument has {names}")
        return [self.instrument.channel(c) for c in channels]

    def written_geometry(self) -> FlatSkyGeometry:
        """The geometry the written maps describe (their CAR WCS, as ``read_map`` reads it).

        Its pixel size equals :attr:`geometry`'s up to the FITS round trip (~1e-14), and
        it carries the WCS; in-memory processing of a draw then gives exactly the numbers
        that processing the written files gives.
        """
        if getattr(self, "_written_geometry", None) is None:
            from astropy.io import fits

            header = fits.PrimaryHDU(np.zeros((1, 1), np.float32), header=self.map_wcs().to_header()).header
            header["NAXIS1"], header["NAXIS2"] = self.geometry.shape[1], self.geometry.shape[0]
            self._written_geometry = FlatSkyGeometry.from_header(
                fits.Header.fromstring(header.tostring()))
        return self._written_geometry

    def fourier_mask(self) -> np.ndarray | None:
        """The preset's Fourier-mode mask when ``output.apply_fourier_mask``, else ``None``."""
        if self.cfg.output.apply_fourier_mask and self.instrument.fourier_mask:
            return fourier_mask(self.geometry, *self.instrument.fourier_mask)
        return None

    def draw_fields(self, seed: int, active=None, keep_parts: bool = False) -> SkyFields:
        """Frequency-independent fields and catalogues of one sky (harmonic, unbeamed)."""
        g = self.geometry
        band = g.lmap <= self.lmax
        comp = self.cfg.components
        on = self.active_components() if active is None else active
        parts, info, kw = {}, {}, {}
        bb = np.zeros(g.hshape, complex)
        if "cmb" in on:
            c = comp.cmb
            h = cmb_mod.lensed_cmb(g, stream(seed, "cmb", "unlensed"), stream(seed, "cmb", "phi"),
                                   self.spectra, lensed=c.lensed, upsample=c.upsample,
                                   order=c.interp_order)
            h *= band
            bb += h
            if keep_parts:
                parts["cmb"] = h
        if "patchy_ksz" in on:
            h, tau_h, clipped = patchy_ksz(g, self.cl_pksz, self.cl_tautau,
                                           stream(seed, "patchy_ksz", "g"),
                                           stream(seed, "patchy_ksz", "tau"))
            h *= band
            bb += h
            info["patchy_ksz_clipped_fraction"] = clipped
            kw["tau"] = tau_h
            if keep_parts:
                parts["patchy_ksz"] = h
        if "late_ksz" in on:
            h = gaussian_harm(g, self.cl_late, stream(seed, "late_ksz"), "late_ksz")
            bb += h
            if keep_parts:
                parts["late_ksz"] = h
        if "tsz" in on:
            cat = self.clusters.draw(g, stream(seed, "tsz"))
            kw["clusters"] = cat
            kw["y"] = paint_y(g, cat, comp.tsz.bin_width) * band
            info["n_clusters"] = len(cat)
        if "cib_clustered" in on:
            kw["cib"] = gaussian_harm(g, self.cl_cib, stream(seed, "cib_clustered"), "cib")
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            if name in on:
                kw[name] = pop.draw(g, stream(seed, name))
                info[f"n_{name}"] = len(kw[name])
        return SkyFields(bb=bb, parts=parts, info=info, **kw)

    def draw_common(self, seed: int, keep_aux: bool = False) -> dict:
        """:meth:`draw_fields` with the config's components, as a dict (older interface;
        keys: :meth:`SkyFields.as_dict`, ``parts`` filled when ``keep_aux``)."""
        return self.draw_fields(seed, keep_parts=keep_aux).as_dict()

    def injected_fluxes(self, nu_ghz: float):
        """Pixel indices and fluxes (Jy) at ``nu_ghz`` of the configured injected sources."""
        g = self.geometry
        ry, rx = np.broadcast_to(np.asarray(g.res_arcmin, float), (2,))
        pix, flux = [], []
        for s in self.cfg.components.point_sources:  # free-form (read-only) mappings
            iy, ix = int(s["y_arcmin"] / ry), int(s["x_arcmin"] / rx)
            pix.append(iy * g.shape[1] + ix)
            if s.get("sed", "radio") == "radio":
                ratio = radio_flux_ratio(nu_ghz, s["nu_ref_ghz"], s.get("alpha", -0.5))
            else:
                ratio = mbb_flux_ratio(nu_ghz, s["nu_ref_ghz"], s.get("beta", 1.5),
                                       s.get("t_dust", 24.0))
            flux.append(s["flux_mjy"] * 1e-3 * float(ratio))
        return np.array(pix, dtype=np.int64), np.array(flux, dtype=float)

    def channel_sky(self, common, channel, parts: dict | None = None,
                    active=None) -> np.ndarray:
        """Unbeamed harmonic sky at ``channel`` (μK·sr); per-component fields into ``parts``.

        ``common`` is a :class:`SkyFields` (or the dict of :meth:`draw_common`).
        """
        f = SkyFields.from_dict(common) if isinstance(common, dict) else common
        on = self.active_components() if active is None else active
        nu = channel.freq_ghz
        comp = self.cfg.components
        sky = f.bb.copy()
        if f.y is not None:
            h = f.y * (T_CMB * 1e6 * float(tsz_sed(nu)))
            sky += h
            if parts is not None:
                parts["tsz"] = h
        if f.cib is not None:
            h = f.cib * float(self.populations.cib.sed(nu))
            sky += h
            if parts is not None:
                parts["cib_clustered"] = h
        for name, pop in (("radio", self.radio), ("dusty", self.dusty)):
            cat = getattr(f, name)
            if cat is not None:
                h = self.paint_sources(cat, pop.flux(cat, nu), nu)
                sky += h
                if parts is not None:
                    parts[name] = h
        if "point_sources" in on and comp.point_sources:
            sky += self.paint_injected(nu)
        return sky

    def paint_sources(self, cat, flux_jy: np.ndarray, nu_ghz: float) -> np.ndarray:
        """Unbeamed harmonic map (μK·sr, band-limited) of catalogue ``cat`` at these fluxes."""
        g = self.geometry
        return paint_point_sources(g, cat.pix, flux_jy, nu_ghz) * (g.lmap <= self.lmax)

    def paint_injected(self, nu_ghz: float) -> np.ndarray:
        """Unbeamed harmonic map of the injected ``components.point_sources`` at ``nu_ghz``."""
        g = self.geometry
        pix, flux = self.injected_fluxes(nu_ghz)
        return paint_point_sources(g, pix, flux, nu_ghz) * (g.lmap <= self.lmax)

    def channel_maps(self, fields: SkyFields, channel, seed: int, hits=None, fmask=None,
                     active=None, parts: dict | None = None) -> list:
        """The ``n_splits`` maps of ``channel`` (real, μK_CMB): beamed sky + split noise.

        A shared-split channel (or any channel without noise) gets one map, the same
        object in every split. ``fmask``
        (harmonic 0/1 mask) is applied to each map when given.
        """
        on = self.active_components() if active is None else active
        g = self.geometry
        signal = self.beamed_map(self.channel_sky(fields, channel, parts, on), channel)
        out = []
        nl2d = self.noise_grid(channel) if "noise" in on else None
        for k in range(self.n_splits):
            if out and (channel.shared_splits or "noise" not in on):
                out.append(out[0])  # one map in every split
                continue
            m = signal + self.noise(seed, channel, k, hits, nl2d) if "noise" in on else signal
            if fmask is not None:
                m = g.harm2map(g.map2harm(m) * fmask)
            out.append(m)
        return out

    def beamed_map(self, sky_harm: np.ndarray, channel) -> np.ndarray:
        g = self.geometry
        b2d = spectrum_to_grid(self.beam(channel), g.lmap)
        return g.harm2map(sky_harm * b2d)

    def noise(self, seed: int, channel, split: int, hits=None, nl2d=None) -> np.ndarray:
        """Noise map of one split (shared-split channels: the same map for every split).

        ``nl2d``: the channel's split-noise power on the grid (:meth:`noise_grid`), when
        several splits are drawn.
        """
        k = 0 if channel.shared_splits else int(split)
        nl = channel.noise_spectrum(self.lmax, self.n_splits, per_split=True)
        h = hits if channel.inhomogeneous and hits is not None else None
        return noise_map(self.geometry, nl, stream(seed, "noise", channel.name, k), hits=h,
                         nl2d=nl2d)

    def noise_grid(self, channel) -> np.ndarray:
        """The split-noise power of ``channel`` on the half-plane grid."""
        return noise_grid(self.geometry,
                          channel.noise_spectrum(self.lmax, self.n_splits, per_split=True))

    def hits(self, seed: int):
        inst = self.cfg.instrument
        if not inst.inhomogeneous_noise or not any(c.inhomogeneous
                                                      for c in self.instrument.channels):
            return None
        return hit_map(self.geometry, stream(seed, "hits"), inst.hit_scatter, inst.hit_ell_scale)

    def mask(self) -> np.ndarray:
        m = self.cfg.mask
        return patch_mask(self.geometry, m.apod_arcmin, m.edge_arcmin, [tuple(h) for h in m.holes])

    # -------------------------------------------------------------------- run
    def run(self, out_dir, seed: int | None = None, preview: bool = False,
            progress: bool = False) -> dict:
        """Draw one sky and write it under ``out_dir`` (atomically); returns the truth dict."""
        from .writer import write_sky  # imported here: the writer is only needed to write

        return write_sky(self, out_dir, seed=seed, preview=preview, progress=progress)
