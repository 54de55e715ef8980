"""Simulation sets for the bias terms: one object per kind, ``splits(idx)`` → leg maps.

Every set has a :meth:`fingerprint` (what it draws: spectra, mask, seed, kind) and
``splits(idx, part)``, the harmonic split maps ``{variant: [m maps]}`` of simulation
``idx`` on the analysis grid, masked like the data. ``part`` names independent
realisations of the same index (``"a"``, ``"b"``: the s, s' of MCN0/RDN0). Draws come from
named streams (:func:`ksztri_infer.seeding.stream`) keyed by (set name, idx, part,
component, split), so simulation ``idx`` is the same on any process or MPI rank.

* :class:`GaussianSimSet` — data-tuned Gaussian simulations (``docs/measurement.md``,
  "Data-tuned simulations"): a signal common to all splits and a noise per split, jointly
  Gaussian over the leg map types (variants) with the measured (cross-)spectra, corrected
  by the mask transfer T_v; optionally carrying a patchy-kSZ field T = g·sqrt(1+τ) with
  known C^ττ (injection and covariance simulations).
* :class:`LensingPairSet` — CMB-only lensed maps S = T̃(x + ∇φ) (remapped on an upsampled
  grid) for MC-N1: two CMB realisations sharing one φ, and a third with an independent φ'.
  (First-order lensing, T̃ + ∇φ·∇T̃, is not accurate on the damping tail the filter uses.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..config import config_hash
from ..flatsky.spectra import smooth_binned
from ..harmonic import HarmonicBackend, LBinner
from ..readers import InputError, load_npz
from ..seeding import stream
from ..sky.ksz import modulate

__all__ = [
    "SplitSpectra",
    "split_powers",
    "measure_split_spectra",
    "theory_split_spectra",
    "GaussianSimSet",
    "LensingPairSet",
    "power_binner",
]


def _digest(*items) -> str:
    """Fingerprint of a simulation set's defining items (arrays by their bytes)."""
    return config_hash(list(items))


def power_binner(geom: HarmonicBackend, mode_mask=None) -> LBinner:
    """Bins one fundamental mode wide up to the grid's corner, for spectra to smooth."""
    dl = min(geom.fundamental)
    edges = np.arange(0.5 * dl, geom.lmap.max() + dl, dl)
    return geom.binner(edges, mode_mask)


@dataclass
class SplitSpectra:
    """ℓ-indexed spectra of the leg maps, divided by w2 and smoothed.

    ``signal[a, b]``: the split-independent part (cross-split average); ``noise[i][a, b]``:
    split i's noise (its auto minus ``signal``); shapes (n_v, n_v, lmax+1), μK².
    """

    variants: list
    signal: np.ndarray
    noise: list
    lmax: int

    def total(self, i: int) -> np.ndarray:
        return self.signal + self.noise[i]

    def scaled(self, t: np.ndarray) -> SplitSpectra:
        """Spectra divided by sqrt(T_a T_b) (t: (n_v, lmax+1))."""
        r = 1.0 / np.sqrt(t[:, None, :] * t[None, :, :])
        return SplitSpectra(self.variants, self.signal * r, [n * r for n in self.noise], self.lmax)


def _psd(c: np.ndarray) -> np.ndarray:
    """Symmetrise and clip negative eigenvalues per ℓ (smoothed estimates can overshoot)."""
    c = 0.5 * (c + np.transpose(c, (1, 0, 2)))
    mats = np.moveaxis(c, -1, 0)
    w, v = np.linalg.eigh(mats)
    w = np.clip(w, 0.0, None)
    return np.moveaxis(np.einsum("lij,lj,lkj->lik", v, w, v), 0, -1)


def split_powers(geom: HarmonicBackend, xa: list, xb: list, w2: float = 1.0):
    """2D half-plane powers of two variants' split maps, divided by w2: the split-average
    cross (signal) power (Σ_{i≠j} a_i b_j* = coadd·coadd* − Σ_i a_i b_i*, over m(m−1)), the
    coadd's power and each split's own power."""
    m = len(xa)
    autos = [geom.power(xa[i], xb[i]) / w2 for i in range(m)]
    coadd = geom.power(sum(xa), sum(xb)) / w2
    cross = (coadd - sum(autos)) / (m * (m - 1)) if m > 1 else coadd
    return cross, coadd / m**2, autos


def measure_split_spectra(geom, splits: dict, w2: float, window: int = 101, mode_mask=None) -> SplitSpectra:
    """Signal and per-split noise spectra of harmonic split maps ``{variant: [m maps]}``."""
    variants = list(splits)
    nv = len(variants)
    m = len(splits[variants[0]])
    binner = power_binner(geom, mode_mask)
    lmax = int(np.ceil(geom.lmap.max()))
    ok = np.isfinite(binner.mode_centers) & (binner.counts > 0)
    centres = binner.mode_centers[ok]

    def smooth(values):
        return smooth_binned(centres, values[ok], lmax, window=window)

    sig = np.zeros((nv, nv, lmax + 1))
    noise = [np.zeros((nv, nv, lmax + 1)) for _ in range(m)]
    for a in range(nv):
        for b in range(a, nv):
            cross2d, _, autos2d = split_powers(geom, splits[variants[a]], splits[variants[b]], w2)
            cross = binner.bin(cross2d)
            sig[a, b] = sig[b, a] = smooth(cross)
            for i in range(m):
                n = smooth(binner.bin(autos2d[i]) - cross)
                noise[i][a, b] = noise[i][b, a] = n
    sig = _psd(sig)
    noise = [_psd(n) for n in noise]
    return SplitSpectra(variants, sig, noise, lmax)


def theory_split_spectra(spectra_file, variants, m: int, lmax: int) -> SplitSpectra:
    """ "Theory" simulation spectra from ``ilc_spectra.npz`` instead of the data: per variant
    the per-split total ``cl_tot_split_<v>`` and noise ``noise_split_<v>``, signal = their
    difference; between variants the signal is taken as fully correlated and the noise
    as uncorrelated (the paper's mis-tuned comparison, not a model of the data)."""
    nv = len(variants)
    sig = np.zeros((nv, nv, lmax + 1))
    noise = np.zeros((nv, nv, lmax + 1))
    z = load_npz(spectra_file, "ILC spectra")  # one InputError naming the file if unreadable
    for a, v in enumerate(variants):
        for key in (f"cl_tot_split_{v}", f"noise_split_{v}"):
            if key not in z:
                raise InputError(f"sims.kind theory needs {key} in {spectra_file}")
        tot, nz = (np.asarray(z[k], float) for k in (f"cl_tot_split_{v}", f"noise_split_{v}"))
        n = min(tot.size, lmax + 1)
        s = np.zeros(lmax + 1)
        s[:n] = np.clip(tot[:n] - nz[:n], 0.0, None)
        s[n:] = s[n - 1] if n else 0.0
        sig[a, a] = s
        noise[a, a, :n] = np.clip(nz[:n], 0.0, None)
        noise[a, a, n:] = noise[a, a, n - 1] if n else 0.0
    for a in range(nv):
        for b in range(a + 1, nv):
            sig[a, b] = sig[b, a] = np.sqrt(sig[a, a] * sig[b, b])
    return SplitSpectra(list(variants), sig, [noise.copy() for _ in range(m)], lmax)


@dataclass
class GaussianSimSet:
    """Data-tuned Gaussian simulations on the analysis grid (module doc).

    ``spectra``: the target (w2-corrected) spectra; the set draws with spectra divided by
    the mask transfer ``T_v`` measured at construction (``n_cal`` draws) so that its
    masked maps have the target power. ``cl_pksz`` and ``cl_tautau`` (ℓ-indexed) make it
    carry the patchy-kSZ field g·sqrt(1+τ) in every variant (the Gaussian part then has
    the signal power minus C^pkSZ, so the total power is unchanged).
    """

    name: str
    geometry: HarmonicBackend
    mask: np.ndarray
    spectra: SplitSpectra
    seed: int
    n_cal: int = 2
    window: int = 101
    mode_mask: np.ndarray | None = None
    cl_pksz: np.ndarray | None = None
    cl_tautau: np.ndarray | None = None
    transfer_v: np.ndarray | None = field(default=None, repr=False)
    noise_library: object | None = None
    noise_offset: int = 0
    noise_stride: int = 1
    noise_rms: dict | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.transfer_v is None:
            self.transfer_v = self._calibrate()
        self._draw_spectra = self.spectra.scaled(self.transfer_v)
        if self.cl_pksz is not None:
            sig = self._draw_spectra.signal.copy()
            n = min(self.cl_pksz.size, sig.shape[-1])
            sig[:, :, :n] -= self.cl_pksz[None, None, :n]
            self._gauss_signal = _psd(sig)
        else:
            self._gauss_signal = self._draw_spectra.signal

    @cached_property
    def _draw_factors(self) -> list:
        """On-grid factors of the drawing spectra (signal, then each split's noise), built
        once per set."""
        return self._factors(self._gauss_signal, self._draw_spectra.noise)

    def _factors(self, signal, noise) -> list:
        return [self.geometry.correlated_field_factor(signal)] + [
            self.geometry.correlated_field_factor(n) for n in noise
        ]

    @property
    def _analysis_kw(self) -> dict:
        """On the sphere the masked map is a temporary that the analysis may weight in place
        (``CarGeometry.map2harm(overwrite=True)``: no weighted copy); the flat call as before."""
        return {"overwrite": True} if getattr(self.geometry, "kernel_form", "") == "casimir" else {}

    @property
    def variants(self) -> list:
        return self.spectra.variants

    @property
    def m(self) -> int:
        return len(self.spectra.noise)

    def _copy(self, **changes) -> GaussianSimSet:
        fields = dict(
            name=self.name,
            geometry=self.geometry,
            mask=self.mask,
            spectra=self.spectra,
            seed=self.seed,
            n_cal=self.n_cal,
            window=self.window,
            mode_mask=self.mode_mask,
            cl_pksz=self.cl_pksz,
            cl_tautau=self.cl_tautau,
            transfer_v=self.transfer_v,
            noise_library=self.noise_library,
            noise_offset=self.noise_offset,
            noise_stride=self.noise_stride,
            noise_rms=self.noise_rms,
        )
        fields.update(changes)
        return GaussianSimSet(**fields)

    def with_ksz(self, name: str, cl_pksz, cl_tautau) -> GaussianSimSet:
        """The same set (same calibration) under another name, carrying a patchy-kSZ field
        with C^ττ (None, None: no kSZ field)."""
        pk = None if cl_pksz is None else np.asarray(cl_pksz, float)
        tt = None if cl_tautau is None else np.asarray(cl_tautau, float)
        return self._copy(name=name, cl_pksz=pk, cl_tautau=tt)

    def with_gaussian_noise(self, name: str) -> GaussianSimSet:
        """The same set (same calibration, no kSZ field) under another name, drawing its
        noise from the Gaussian model even where this set reads noise files."""
        return self._copy(
            name=name, cl_pksz=None, cl_tautau=None, noise_library=None, noise_offset=0, noise_stride=1
        )

    def with_noise_files(self, name: str, library, offset: int, stride: int = 1) -> GaussianSimSet:
        """The same set taking the noise of simulation idx (part p) from ``library``
        simulation ``offset + stride·idx + p`` (p = 0 for part "a", 1 for "b")."""
        return self._copy(
            name=name, noise_library=library, noise_offset=int(offset), noise_stride=int(stride)
        )

    def fingerprint(self) -> str:
        parts = [
            self.name,
            self.seed,
            *self.geometry.grid_key,
            self.mask,
            self.spectra.signal,
            *self.spectra.noise,
            self.transfer_v,
            self.variants,
        ]
        if self.cl_pksz is not None:
            parts += [self.cl_pksz, self.cl_tautau]
        if self.noise_library is not None:
            parts += [self.noise_library.template, self.noise_offset, self.noise_stride]
        if self.noise_rms is not None:
            parts += ["noise_rms", *[self.noise_rms[v] for v in self.variants]]
        return _digest(*parts)

    # ---------------------------------------------------------------- drawing
    def _maps(self, factors, rng_key, mask=None, inhomogeneous=True) -> dict:
        """Masked harmonic split maps drawn with ``factors`` (signal, then each split's noise);
        the drawn noise is modulated by ``noise_rms`` when the set has one and
        ``inhomogeneous``."""
        g = self.geometry
        mask = self.mask if mask is None else mask
        sig = self._draw(factors, rng_key, None)
        extra = None
        if self.cl_pksz is not None:
            gk = g.harm2map(g.gaussian_harm(self.cl_pksz, stream(self.seed, *rng_key, "pksz_g"), "cl_pksz"))
            tau = g.harm2map(
                g.gaussian_harm(self.cl_tautau, stream(self.seed, *rng_key, "tau"), "cl_tautau")
            )
            extra = modulate(gk, tau)
        out = {v: [] for v in self.variants}
        lib = self.noise_library if rng_key[0] != "calibration" else None
        if lib is not None:
            if len(rng_key) != 3:
                raise ValueError("simulations with noise files have no sub-streams (sub=None only)")
            _, idx, part = rng_key
            sim = self.noise_offset + self.noise_stride * idx + (1 if part == "b" else 0)
        rms = self.noise_rms if (inhomogeneous and lib is None) else None
        if rms is not None:
            sig_maps = [g.harm2map(h, check=False) for h in sig]
        for i in range(len(factors) - 1):
            if lib is None:
                nz = self._draw(factors, rng_key, i)
            else:
                nz = [lib.read(sim, i, v) for v in self.variants]
            for a, v in enumerate(self.variants):
                if rms is not None:
                    mp = g.harm2map(nz[a], check=False, overwrite=True)
                    mp *= rms[v][i]
                    mp += sig_maps[a]
                else:
                    # drawn fields are finite by construction: only user noise files are checked
                    mp = g.harm2map(sig[a] + nz[a], check=lib is not None, overwrite=True)
                if extra is not None:
                    mp += extra
                mp *= mask
                out[v].append(g.map2harm(mp, check=False, **self._analysis_kw))
        return out

    def _draw(self, factors, rng_key, split: int | None) -> list:
        """The signal's draw (``split`` None) or split ``split``'s noise, from its named stream."""
        if split is None:
            return factors[0].draw(stream(self.seed, *rng_key, "signal"))
        return factors[1 + split].draw(stream(self.seed, *rng_key, "noise", split))

    def _unmasked(self, factors, rng_key, ones) -> dict:
        """The calibration's unmasked reference: the draws' own power. On the periodic flat
        patch, the maps of mask 1 (their alms, through a round trip); on the sphere the
        drawn full-sky alms themselves, since a band of mask 1 is not the whole sky."""
        if getattr(self.geometry, "kernel_form", "cartesian") != "casimir":
            return self._maps(factors, rng_key, mask=ones, inhomogeneous=False)
        sig = self._draw(factors, rng_key, None)
        noise = [self._draw(factors, rng_key, i) for i in range(len(factors) - 1)]
        return {v: [sig[a] + nz[a] for nz in noise] for a, v in enumerate(self.variants)}

    def splits(self, idx: int, part: str = "a", sub: int | None = None) -> dict:
        """Harmonic masked split maps ``{variant: [m maps]}`` of simulation ``idx``.

        ``sub`` names one of several independent simulations attached to index ``idx``
        (streams keyed by (set, idx, sub, part)): the pairs of a per-realisation RDN0 of
        covariance simulation ``idx``; None (the default) is the index's own simulation.
        """
        key = (self.name, int(idx), part) if sub is None else (self.name, int(idx), int(sub), part)
        return self._maps(self._draw_factors, key)

    def _calibrate(self) -> np.ndarray:
        """T_v(ℓ): the masked (w2-corrected) over the unmasked power of the same ``n_cal``
        draws at the target power — the mask's effect on the power beyond w2, free of the
        draws' cosmic variance (a ratio to the target spectrum would imprint the draws'
        per-ℓ scatter, a few per cent, on every simulation)."""
        nv = len(self.spectra.variants)
        if self.n_cal <= 0:
            return np.ones((nv, self.spectra.lmax + 1))
        w2 = self.geometry.wn(self.mask, 2)
        ones = np.ones_like(self.mask)

        def total(got):
            return np.array(
                [got.signal[a, a] + np.mean([n[a, a] for n in got.noise], axis=0) for a in range(nv)]
            )

        factors = self._factors(self.spectra.signal, self.spectra.noise)
        masked = unmasked = 0.0
        for c in range(self.n_cal):
            key = ("calibration", c)
            masked = masked + total(
                measure_split_spectra(
                    self.geometry,
                    self._maps(factors, key),
                    w2,
                    self.window,
                    self.mode_mask,
                )
            )
            unmasked = unmasked + total(
                measure_split_spectra(
                    self.geometry,
                    self._unmasked(factors, key, ones),
                    1.0,
                    self.window,
                    self.mode_mask,
                )
            )
        t = np.ones((nv, self.spectra.lmax + 1))
        ok = unmasked > 0
        t[ok] = masked[ok] / unmasked[ok]
        return np.clip(t, 0.5, 2.0)


@dataclass
class LensingPairSet:
    """Lensed CMB-only maps for MC-N1 (module doc), masked, one per variant.

    ``splits(idx, part)``: part ``"1"`` is S(T̃₁, φ), ``"2"`` is S(T̃₂, φ), ``"2'"`` is
    S(T̃₂, φ'); each is ``{variant: [one map]}`` (the CMB has the same map in every leg).
    """

    name: str
    geometry: HarmonicBackend
    mask: np.ndarray
    cl_unlensed: np.ndarray
    cl_phi: np.ndarray
    variants: list
    seed: int
    upsample: int = 2

    m = 1

    def fingerprint(self) -> str:
        return _digest(
            self.name,
            self.seed,
            *self.geometry.grid_key,
            self.mask,
            self.cl_unlensed,
            self.cl_phi,
            self.variants,
            "remapped",
            self.upsample,
        )

    def _lensed(self, t_harm, phi_harm) -> np.ndarray:
        g = self.geometry
        if getattr(g, "kernel_form", "cartesian") == "casimir":
            # the sphere: pixell's geodesic remapping, T̃ by a non-uniform SHT (docs/sphere.md)
            from ..sphere.simtools import lens_map as lens_car

            return g.map2harm(lens_car(g.shape, g.wcs, t_harm, phi_harm) * self.mask)
        from ..sky.cmb import lens_map

        mp = lens_map(g, t_harm, phi_harm, upsample=self.upsample)
        return g.map2harm(mp * self.mask)

    def splits(self, idx: int, part: str = "1") -> dict:
        if part not in ("1", "2", "2'"):
            raise ValueError(f"part must be '1', '2' or \"2'\", got {part!r}")
        g = self.geometry
        key = (self.name, int(idx))
        cmb = "cmb1" if part == "1" else "cmb2"
        phi = "phi2" if part == "2'" else "phi"
        t = g.gaussian_harm(self.cl_unlensed, stream(self.seed, *key, cmb), "cl_unlensed")
        p = g.gaussian_harm(self.cl_phi, stream(self.seed, *key, phi), "cl_phi")
        h = self._lensed(t, p)
        return {v: [h] for v in self.variants}
