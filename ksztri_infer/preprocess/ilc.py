"""Harmonic-space internal linear combination (ILC), minimum-variance and constrained.

``docs/preprocess.md`` ("Harmonic ILC"). Per multipole ℓ, with C_ℓ the n×n covariance of the beam-deconvolved
channel maps (μK², heavily Savitzky–Golay smoothed), a the CMB/kSZ SED (= 1 in CMB
temperature units) and A = [a, b_1, …] the SEDs to keep (a) and to null (b_k):

    minimum variance:  w = C⁻¹ a / (aᵀ C⁻¹ a)
    constrained:       w = C⁻¹ A (Aᵀ C⁻¹ A)⁻¹ e₁     (w·a = 1, w·b_k = 0)

A channel has no information at ℓ where its beam B_ℓ falls below ``beam_floor`` (or ℓ is
beyond ``lmax``): there it is left out of the solve and its weight is 0, so nothing is
divided by a vanishing beam. The covariance is diagonally loaded by ``regularization``
× its mean diagonal at each ℓ (a stated, tiny regularisation); a covariance whose
condition number still exceeds 1e12, or fewer active channels than constraints at some
ℓ, is an error naming that ℓ.

Variants: ``mv``, ``tsz_nulled``, ``cib_nulled``, ``tsz_cib_nulled``. Harmonic maps and
spectra go through the geometry's harmonic-backend protocol (``docs/harmonic_backend.md``):
``spectrum_on_grid``, ``binner``, ``fundamental``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..flatsky.spectra import smooth_binned
from ..harmonic import HarmonicBackend
from ..seds import cib_sed_cmb, tsz_sed

__all__ = [
    "VARIANTS",
    "ILCChannel",
    "sed_vector",
    "constrained_weights",
    "HarmonicILC",
    "measure_cross_spectra",
    "deconvolve",
    "deconvolve_spectra",
    "fourier_kept_fraction",
]

#: bins where the Fourier-mode mask keeps less than this fraction of the modes (CAR maps,
#: where the mask is a map operation) are left out of the spectra, as empty bins are
MIN_KEPT_FRACTION = 0.2

VARIANTS = {
    "mv": (),
    "tsz_nulled": ("tsz",),
    "cib_nulled": ("cib",),
    "tsz_cib_nulled": ("tsz", "cib"),
}

MAX_CONDITION = 1e12


@dataclass(frozen=True, eq=False)
class ILCChannel:
    """A frequency channel: band centre (GHz) and ℓ-indexed beam transfer B_ℓ."""

    name: str
    freq_ghz: float
    beam: np.ndarray
    shared_splits: bool = False


def sed_vector(freqs_ghz, component: str, cib_beta: float = 1.2, cib_t_k: float = 24.0,
               cib_ref_ghz: float = 353.0) -> np.ndarray:
    """SED of ``component`` ('cmb', 'tsz', 'cib') at the band centres, CMB temperature units.

    tSZ: f(x) = x coth(x/2) − 4; CIB: ν^{3+β}/(e^{hν/kT}−1)·(dB/dT)⁻¹ normalised at
    ``cib_ref_ghz`` (the normalisation is irrelevant for nulling).
    """
    nu = np.asarray(freqs_ghz, dtype=float)
    if component == "cmb":
        return np.ones_like(nu)
    if component == "tsz":
        return tsz_sed(nu)
    if component == "cib":
        if not (np.isfinite(cib_beta) and np.isfinite(cib_t_k) and cib_t_k > 0):
            raise ValueError(f"CIB SED needs finite beta and T > 0, got beta={cib_beta}, T={cib_t_k}")
        return cib_sed_cmb(nu, cib_ref_ghz, cib_beta, cib_t_k)
    raise ValueError(f"unknown SED component {component!r}; use 'cmb', 'tsz' or 'cib'")


def constrained_weights(cov: np.ndarray, seds: np.ndarray, active: np.ndarray | None = None,
                        regularization: float = 1e-9, ell=None) -> np.ndarray:
    """ILC weights per ℓ: w = C⁻¹A(AᵀC⁻¹A)⁻¹e₁ on the active channels, 0 elsewhere.

    ``cov``: (n, n, nell); ``seds``: (k, n), first row the preserved SED; ``active``:
    (n, nell) booleans. Returns (n, nell). With k = 1 this is the minimum-variance ILC.
    """
    cov = np.asarray(cov, dtype=float)
    seds = np.atleast_2d(np.asarray(seds, dtype=float))
    n, _, nell = cov.shape
    k = seds.shape[0]
    if seds.shape[1] != n:
        raise ValueError(f"seds have {seds.shape[1]} channels, covariance has {n}")
    if not np.all(np.isfinite(cov)):
        raise ValueError("channel covariance contains NaN or inf")
    active = np.ones((n, nell), bool) if active is None else np.asarray(active, bool)
    ell = np.arange(nell) if ell is None else np.asarray(ell)
    w = np.zeros((n, nell))
    patterns, inverse = np.unique(active.T, axis=0, return_inverse=True)
    inverse = np.ravel(inverse)
    for p_idx, pattern in enumerate(patterns):
        ls = np.nonzero(inverse == p_idx)[0]
        ch = np.nonzero(pattern)[0]
        if ch.size == 0:
            continue  # no channel has information here: weights stay 0
        if ch.size < k:
            raise ValueError(
                f"only {ch.size} channel(s) have information at ℓ = {ell[ls[0]]}–{ell[ls[-1]]}, "
                f"fewer than the {k} SED constraints; lower lmax or null fewer components"
            )
        c = np.moveaxis(cov[np.ix_(ch, ch)][:, :, ls], -1, 0)  # (nl, na, na)
        load = regularization * np.trace(c, axis1=1, axis2=2) / ch.size
        c = c + load[:, None, None] * np.eye(ch.size)
        if np.any(np.trace(c, axis1=1, axis2=2) <= 0):
            bad = ell[ls[np.argmax(np.trace(c, axis1=1, axis2=2) <= 0)]]
            raise ValueError(f"channel covariance is zero at ℓ = {bad}; the maps carry no power there")
        cond = np.linalg.cond(c)
        if np.any(~np.isfinite(cond) | (cond > MAX_CONDITION)):
            bad = ell[ls[np.argmax(~np.isfinite(cond) | (cond > MAX_CONDITION))]]
            raise ValueError(
                f"channel covariance is singular at ℓ = {bad} (condition number > {MAX_CONDITION:.0e})"
            )
        a = seds[:, ch].T  # (na, k)
        cinv_a = np.linalg.solve(c, np.broadcast_to(a, (ls.size,) + a.shape))  # (nl, na, k)
        m = np.einsum("ia,lib->lab", a, cinv_a)  # Aᵀ C⁻¹ A, (nl, k, k)
        e1 = np.zeros(k)
        e1[0] = 1.0
        coef = np.linalg.solve(m, np.broadcast_to(e1, (ls.size, k))[..., None])[..., 0]  # (nl, k)
        w[np.ix_(ch, ls)] = np.einsum("lik,lk->il", cinv_a, coef)
    return w


def deconvolve(geometry: HarmonicBackend, harm: np.ndarray, beam: np.ndarray, beam_floor: float,
               lmax: float) -> np.ndarray:
    """harm / B_ℓ where B_ℓ ≥ ``beam_floor`` and |l| ≤ lmax, 0 elsewhere."""
    b = geometry.spectrum_on_grid(beam)
    ok = (b >= beam_floor) & (geometry.lmap <= lmax)
    out = np.zeros_like(harm)
    out[ok] = harm[ok] / b[ok]
    return out


def _bin_edges(geometry: HarmonicBackend, lmax: float) -> np.ndarray:
    """Annuli one fundamental mode wide, starting above the L = 0 (mean) mode; on a CAR
    band (whose fundamental is 1) at its ``footprint_lmin``, the analogue of the flat
    patch's fundamental (``docs/sphere.md``, "ILC on the sphere"): the smoothed spectra
    are held constant below the first bin, as below the fundamental on the flat grid."""
    width = max(1.0, float(max(geometry.fundamental)))
    lo = getattr(geometry, "footprint_lmin", None)
    start = 0.5 * width if lo is None else max(lo - 0.5 * width, 0.5 * width)
    return np.arange(start, lmax + 2 * width, width)


def fourier_kept_fraction(ell, lx_cut: float, ly_cut: float) -> np.ndarray:
    """The fraction of an isotropic field's modes on the circle |l| = ℓ that the Fourier-mode
    mask keeps (|l_x| ≥ lx_cut and |l_y| ≥ ly_cut): [arccos(lx_cut/ℓ) − arcsin(ly_cut/ℓ)]₊/(π/2),
    0 at ℓ = 0. On CAR maps the mask is applied to the map (a 2D FFT of its pixels), and the
    pseudo-power of the kept modes divided by this fraction estimates C_ℓ
    (``docs/sphere.md``, "ILC on the sphere")."""
    ell = np.asarray(ell, dtype=float)
    safe = np.where(ell > 0, ell, 1.0)
    phi = np.arccos(np.minimum(1.0, lx_cut / safe)) - np.arcsin(np.minimum(1.0, ly_cut / safe))
    return np.where(ell > 0, np.maximum(phi, 0.0) / (0.5 * np.pi), 0.0)


def measure_cross_spectra(geometry: HarmonicBackend, harms_a, harms_b=None, lmax: float = 8000,
                          w2: float = 1.0, mode_mask=None, window: int = 301, order: int = 2,
                          kept_fraction=None):
    """Smoothed ℓ-indexed cross-spectra C[a_i, b_j] / w2 of lists of harmonic maps.

    Annuli one fundamental mode wide, interpolated to integer ℓ and Savitzky–Golay
    smoothed (``window``, ``order``) by :func:`~ksztri_infer.flatsky.spectra.smooth_binned`
    (as D_ℓ = ℓ(ℓ+1)C_ℓ). Returns
    (n_a, n_b, lmax+1) in map units squared. Smooth beam-convolved maps' spectra and
    divide by the beams afterwards (:func:`deconvolve_spectra`): deconvolved spectra rise
    too steeply for a local quadratic. ``kept_fraction`` (ℓ-indexed, CAR maps filtered by the
    Fourier-mode mask): each bin is divided by it, bins below ``MIN_KEPT_FRACTION`` left out.
    """
    harms_b = harms_a if harms_b is None else harms_b
    if w2 <= 0:
        raise ValueError(f"w2 must be > 0, got {w2}")
    binner = geometry.binner(_bin_edges(geometry, lmax), mode_mask=mode_mask)
    filled = binner.counts > 0
    if kept_fraction is not None:
        at = np.rint(np.nan_to_num(binner.mode_centers)).astype(int)  # empty bins: NaN centres
        frac = np.asarray(kept_fraction, float)[at]
        filled &= frac >= MIN_KEPT_FRACTION
    centers = binner.mode_centers[filled]
    out = np.zeros((len(harms_a), len(harms_b), int(lmax) + 1))
    for i, a in enumerate(harms_a):
        for j, b in enumerate(harms_b):
            if harms_b is harms_a and j < i:
                out[i, j] = out[j, i]
                continue
            cl = binner.spectrum(a, b)[filled] / w2
            if kept_fraction is not None:
                cl = cl / frac[filled]
            out[i, j] = smooth_binned(centers, cl, lmax, window, order)
    return out


def deconvolve_spectra(cov: np.ndarray, beams, beam_floor: float) -> np.ndarray:
    """C_ij / (B_i B_j) for ℓ-indexed beams; 0 where either beam is below ``beam_floor``."""
    cov = np.asarray(cov, dtype=float)
    nell = cov.shape[-1]
    b = np.array([np.asarray(bm, float)[:nell] for bm in beams])
    ok = b >= beam_floor
    inv = np.where(ok, 1.0 / np.where(ok, b, 1.0), 0.0)
    return cov * inv[:, None, :] * inv[None, :, :]


class HarmonicILC:
    """ILC weights and products for a set of channels with a measured covariance.

    Parameters
    ----------
    channels : list of ILCChannel
    cov : array (n, n, lmax+1)
        Covariance of the beam-deconvolved channel maps (μK², ℓ-indexed) used for weights.
    lmax : float
        Largest multipole of the ILC (weights are 0 above).
    beam_floor : float
        Channels with B_ℓ below this carry no information at ℓ.
    """

    def __init__(self, channels, cov, lmax: float, beam_floor: float = 1e-3,
                 cib_beta: float = 1.2, cib_t_k: float = 24.0, cib_ref_ghz: float = 353.0,
                 regularization: float = 1e-9):
        channels = list(channels)
        n = len(channels)
        if n < 1:
            raise ValueError("the ILC needs at least one channel")
        cov = np.asarray(cov, dtype=float)
        nell = int(lmax) + 1
        if cov.shape[:2] != (n, n) or cov.shape[2] < nell:
            raise ValueError(f"cov must have shape ({n}, {n}, ≥{nell}), got {cov.shape}")
        if not 0 < beam_floor < 1:
            raise ValueError(f"beam_floor must be in (0, 1), got {beam_floor}")
        for ch in channels:
            if np.asarray(ch.beam).size < nell:
                raise ValueError(f"beam of channel {ch.name} is shorter than lmax = {lmax}")
        self.channels = channels
        self.freqs = np.array([c.freq_ghz for c in channels], dtype=float)
        self.lmax = float(lmax)
        self.ell = np.arange(nell)
        self.cov = cov[:, :, :nell]
        self.beam_floor = beam_floor
        self.cib = dict(cib_beta=cib_beta, cib_t_k=cib_t_k, cib_ref_ghz=cib_ref_ghz)
        self.regularization = regularization
        # active on [ℓ, ℓ+1] (both ends above the floor), so that every 2D mode a linearly
        # interpolated non-zero weight reaches is also deconvolved (beams fall with ℓ)
        act = []
        for c in channels:
            b = np.asarray(c.beam, float)
            b_next = np.append(b[1:], b[-1])[:nell]
            act.append((b[:nell] >= beam_floor) & (b_next >= beam_floor))
        self.active = np.array(act)

    def seds(self, variant: str) -> np.ndarray:
        """(k, n) SED matrix: CMB first, then the nulled components of ``variant``."""
        if variant not in VARIANTS:
            raise ValueError(f"unknown ILC variant {variant!r}; choose from {list(VARIANTS)}")
        comps = ("cmb",) + VARIANTS[variant]
        return np.array([sed_vector(self.freqs, c, **self.cib) for c in comps])

    def weights(self, variant: str = "mv") -> np.ndarray:
        """Weights (n, lmax+1) on the beam-deconvolved channel maps."""
        cache = self.__dict__.setdefault("_weights", {})
        if variant not in cache:
            cache[variant] = constrained_weights(self.cov, self.seds(variant), self.active,
                                                 self.regularization, self.ell)
        return cache[variant]

    def combine_spectra(self, variant: str, cov=None) -> np.ndarray:
        """wᵀ C w per ℓ for a channel covariance C (default: the ILC's own): the ILC map's
        beam-deconvolved power from that covariance (μK²)."""
        w = self.weights(variant)
        c = self.cov if cov is None else np.asarray(cov, dtype=float)[:, :, : self.ell.size]
        return np.einsum("il,ijl,jl->l", w, c, w)

    def combine_deconvolved(self, geometry: HarmonicBackend, harms, variant: str = "mv") -> np.ndarray:
        """Σ_i w_i(ℓ) D_i(l) for beam-deconvolved harmonic channel maps D_i (see :func:`deconvolve`)."""
        harms = list(harms)
        if len(harms) != len(self.channels):
            raise ValueError(f"got {len(harms)} channel maps for {len(self.channels)} channels")
        w = self.weights(variant)
        out = np.zeros(geometry.hshape, dtype=complex)
        for i, (ch, h) in enumerate(zip(self.channels, harms)):
            out += geometry.spectrum_on_grid(w[i]) * geometry.check_harm(h, f"map of {ch.name}")
        return out

    def apply(self, geometry: HarmonicBackend, harms, variant: str = "mv") -> np.ndarray:
        """ILC of beam-convolved harmonic channel maps: Σ_i w_i(ℓ) T_i(l) / B_i(ℓ).

        Returns the beam-deconvolved ILC map (harmonic), band-limited to lmax.
        """
        harms = list(harms)
        if len(harms) != len(self.channels):
            raise ValueError(f"got {len(harms)} channel maps for {len(self.channels)} channels")
        dec = [deconvolve(geometry, geometry.check_harm(h, f"map of {ch.name}"), ch.beam,
                          self.beam_floor, self.lmax) for ch, h in zip(self.channels, harms)]
        return self.combine_deconvolved(geometry, dec, variant)
