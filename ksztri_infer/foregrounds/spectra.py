"""ΔC_L^KK of residual foreground maps: mean field and Gaussian N0 removed.

``docs/foregrounds.md``, "ΔC_L^KK of a residual map". For realisation i of a component's
residual map r (noise-free and the same in every split, so the coadd estimator is the
cross-split one: every K(r_i, r_j) is the same K):

    ΔC_i = { C[K^{AB}(r_i) − K̄₁, K^{CD}(r_i) − K̄₂] − w4 N0_i } / w4

* K̄₁, K̄₂: the mean field, from two independent halves so that
  E C[K − K̄₁, K − K̄₂] = C[K, K] − C[⟨K⟩, ⟨K⟩] with no 1/N bias. ``mean_field: gaussian``
  (default): per sky, K of ``n_mf`` masked Gaussian fields with that sky's own smoothed
  2D power (joint over the leg variants) — the measurement's data-tuned mean field, which
  follows a sky whose residual power is far from the others'; ``mean_field: sims``: the
  means over two halves of the *other* realisations (leave-one-out);
* N0_i: the analytic Gaussian N0 of the estimator pair (``n0_work``) with r_i's own
  power P_i (w2-corrected, Gaussian-smoothed 2D power), N0_i = N0[P_i; P_i] (``n0_form:
  own``, the default): the disconnected part of that sky's four-point function. The
  alternative ``rd_linear``,

      N0_i = N0[P_i^{AC}, P̄^{BD}; P_i^{AD}, P̄^{BC}] + N0[P̄^{AC}, P_i^{BD}; P̄^{AD}, P_i^{BC}] − N0[P̄; P̄],

  with P̄ the mean over the realisations, is the RDN0 form: unbiased to first order in
  P_i − P̄ but biased by −N0[P_i − P̄; P_i − P̄] when one sky's residual power is far from
  the mean (a bright residual source changes the power of every component through the
  ILC weights), which residual foreground skies do. For hardened estimators ``n0_work`` is the hardened
  one, Σ_ij c_i c_j N0(x̂_i, x̂_j): the footnote formula of the paper's §5 for one
  contaminant, see :func:`n0_bh_footnote`;
* w4 of the mask (no transfer function: the residual has no Fourier-mode-mask transfer
  beyond the filter's, which the estimator already includes; T_L of the measurement is
  applied when a template is compared with a measured spectrum).
"""

from __future__ import annotations

import numpy as np

from ..measure.semianalytic import data_power_2d
from ..seeding import stream
from . import curved

__all__ = ["ComponentK", "dclkk_samples", "component_spectra", "cross_terms", "sem", "n0_bh_footnote",
           "delta_amplitude", "delta_amplitudes", "amplitude_weights", "sample_distribution"]


def _key(a, b):
    return tuple(sorted((a, b)))


class ComponentK:
    """K's and 2D powers of one component's residual over realisations, for one KPair."""

    #: the Gaussian mean-field draws keep the power within this many multipoles of the
    #: filter's ℓ range (the mask couples modes over ~ 2π / apodisation ≪ 1000)
    MF_BAND = 1000.0

    def __init__(self, pair, w2: float, w4: float, smooth_pix: float = 2.0, mask=None,
                 n_mf: int = 0, seed: int = 0, name: str = "fg"):
        self.pair, self.w2, self.w4, self.smooth = pair, float(w2), float(w4), float(smooth_pix)
        A, B, C, D = pair.legs
        vs = pair.variants
        self.pkeys = sorted({_key(A, C), _key(B, D), _key(A, D), _key(B, C)}
                            | {_key(a, b) for a in vs for b in vs})
        self.mask, self.n_mf, self.seed, self.name = mask, int(n_mf), int(seed), name
        if self.n_mf and (self.n_mf < 2 or mask is None):
            raise ValueError("a Gaussian mean field needs n_mf ≥ 2 and the mask")
        self.k_ab, self.k_cd, self.power, self.mf = [], [], [], []
        #: the sphere backend: powers per ℓ, Gaussian draws as alms (:mod:`.curved`)
        self.curved = pair.work.kernel_form == "casimir"

    def add(self, harms: dict, index: int = 0) -> None:
        """Add one realisation: ``harms[variant]`` harmonic residual on the analysis grid
        (``index`` names its Gaussian mean-field draws)."""
        p = self.pair
        f = p.filter({v: [harms[v]] for v in p.variants}, "fg")
        self.k_ab.append(p.kcoadd("ab", f, f))
        self.k_cd.append(self.k_ab[-1] if p.same_cd else p.kcoadd("cd", f, f))
        if self.curved:  # per-ℓ powers and alm draws (:mod:`.curved`)
            pw = curved.ell_powers(curved.input_grid(p), harms, self.pkeys, self.w2, self.smooth)
            draw = self._gaussian_k_sphere
        else:
            one = {v: [harms[v]] for v in p.variants}
            pw = {k: data_power_2d(p.work, one, k[0], k[1], self.w2, False, self.smooth)
                  for k in self.pkeys}
            draw = self._gaussian_k
        self.power.append(pw)
        if self.n_mf:
            ks = [draw(pw, index, j) for j in range(self.n_mf)]
            h1, h2 = ks[0::2], ks[1::2]
            self.mf.append((np.mean([k[0] for k in h1], axis=0), np.mean([k[1] for k in h2], axis=0)))

    def _gaussian_k(self, pw, index, j):
        """(K^AB, K^CD) of a masked Gaussian field with the 2D (cross-)powers ``pw``."""
        p, g = self.pair, self.pair.work
        vs = p.variants
        rng = stream(self.seed, "fg_meanfield", self.name, int(index), int(j))
        white = [g.map2harm(rng.standard_normal(g.shape)) / np.sqrt(g.pixel_area) for _ in vs]
        # Cholesky per mode of the variant covariance (clipped at zero)
        n = len(vs)
        cov = np.empty((n, n) + g.hshape)
        for a in range(n):
            for b in range(n):
                cov[a, b] = pw[_key(vs[a], vs[b])]
        # only the filter's ℓ range and its neighbours: the residual's power at low ℓ is
        # the masked map's mean (the mask's own transform), which a second masking of the
        # draw would leak into the filter's range
        k = getattr(p.est["ab"], "primary", p.est["ab"])
        keep = (g.lmap >= k.lmin - self.MF_BAND) & (g.lmap <= k.lmax + self.MF_BAND)
        cov = np.moveaxis(cov * keep, (0, 1), (-2, -1))
        w, v = np.linalg.eigh(cov)
        root = v * np.sqrt(np.clip(w, 0.0, None))[..., None, :]
        maps = {}
        for a, va in enumerate(vs):
            h = sum(root[..., a, b] * white[b] for b in range(n))
            maps[va] = [g.map2harm(g.harm2map(h) * self.mask)]
        f = p.filter(maps, "mf")
        kab = p.kcoadd("ab", f, f)
        return kab, (kab if p.same_cd else p.kcoadd("cd", f, f))

    def _gaussian_k_sphere(self, pw, index, j):
        """(K^AB, K^CD) of a masked Gaussian field with the per-ℓ (cross-)spectra ``pw``."""
        p = self.pair
        k = getattr(p.est["ab"], "primary", p.est["ab"])
        rng = stream(self.seed, "fg_meanfield", self.name, int(index), int(j))
        maps = curved.gaussian_harms(curved.input_grid(p), pw, p.variants,
                                     (k.lmin - self.MF_BAND, k.lmax + self.MF_BAND), self.mask, rng)
        f = p.filter(maps, "mf")
        kab = p.kcoadd("ab", f, f)
        return kab, (kab if p.same_cd else p.kcoadd("cd", f, f))

    @property
    def n(self) -> int:
        return len(self.k_ab)


def _n0(pair, d, s):
    A, B, C, D = pair.legs
    ab, cd = pair.est["ab"], pair.est["cd"]
    return ab.n0_work(cd, cl_ac=d[_key(A, C)], cl_bd=s[_key(B, D)], cl_ad=d[_key(A, D)],
                      cl_bc=s[_key(B, C)])


def dclkk_samples(ck: ComponentK, n0_form: str = "own") -> dict:
    """Per-realisation ΔC_i (module doc) and their parts, binned: ``samples`` (n, nbins),
    ``raw`` (mean-field-subtracted spectra), ``n0`` (w4 N0_i), ``n0_mean`` (their mean)."""
    if n0_form not in ("own", "rd_linear"):
        raise ValueError(f"n0_form must be 'own' or 'rd_linear', got {n0_form!r}")
    p, n = ck.pair, ck.n
    if n < 3 and not ck.mf:
        raise ValueError(f"the leave-one-out mean field needs ≥ 3 realisations, got {n}")
    if n < 1:
        raise ValueError("no realisation added")
    kab, kcd = np.array(ck.k_ab), np.array(ck.k_cd)
    pbar = {k: np.mean([pw[k] for pw in ck.power], axis=0) for k in ck.pkeys}
    n_ss = _n0(p, pbar, pbar) if n0_form == "rd_linear" else None
    raw, n0 = [], []
    for i in range(n):
        if ck.mf:
            mf1, mf2 = ck.mf[i]
        else:
            others = [j for j in range(n) if j != i]
            h1, h2 = others[0::2], others[1::2]
            mf1, mf2 = kab[h1].mean(axis=0), kcd[h2].mean(axis=0)
        raw.append(p.auto(kab[i] - mf1, kcd[i] - mf2))
        pi = ck.power[i]
        if n0_form == "own":
            n0.append(ck.w4 * p.binner.bin(_n0(p, pi, pi).real))
            continue
        A, B, C, D = p.legs
        swap = {_key(A, C): pbar[_key(A, C)], _key(B, D): pi[_key(B, D)],
                _key(A, D): pbar[_key(A, D)], _key(B, C): pi[_key(B, C)]}
        n_ds = _n0(p, pi, pbar)
        n_sd = p.est["ab"].n0_work(p.est["cd"], cl_ac=swap[_key(A, C)], cl_bd=swap[_key(B, D)],
                                   cl_ad=swap[_key(A, D)], cl_bc=swap[_key(B, C)])
        n0.append(ck.w4 * p.binner.bin((n_ds + n_sd - n_ss).real))
    raw, n0 = np.array(raw), np.array(n0)
    return {"samples": (raw - n0) / ck.w4, "raw": raw, "n0": n0,
            "n0_mean": n0.mean(axis=0)}


def component_spectra(ck: ComponentK, harms: list, seeds, n0_form: str = "own") -> dict:
    """Add every realisation (``harms[i]``: ``{variant: harmonic residual}`` of sky
    ``seeds[i]``) to ``ck`` and return the component's binned template: ``dclkk`` (mean
    ΔC over the skies), ``dclkk_err`` (:func:`sem`), ``samples`` (per sky), ``n0`` (mean
    w4 N0 removed) and ``raw`` (mean mean-field-subtracted spectrum)."""
    for seed, h in zip(seeds, harms):
        ck.add(h, index=seed)
    d = dclkk_samples(ck, n0_form)
    s = d["samples"]
    return {"dclkk": s.mean(axis=0), "dclkk_err": sem(s), "samples": s,
            "n0": d["n0_mean"], "raw": d["raw"].mean(axis=0)}


def cross_terms(components: dict) -> dict:
    """ΔC of the total less the sum of the components' (per sky), its mean and
    :func:`sem`: the cross terms of the quartic ΔC (``components``: name → the dicts of
    :func:`component_spectra`, one named ``total``)."""
    parts = [c for c in components if c not in ("total",)]
    cross = components["total"]["samples"] - sum(components[c]["samples"] for c in parts)
    return {"dclkk": cross.mean(axis=0), "dclkk_err": sem(cross)}


def sem(s) -> np.ndarray:
    """Standard error of the mean over the rows of ``s``; NaN for a single realisation."""
    s = np.asarray(s, float)
    if s.shape[0] < 2:
        return np.full(s.shape[1:], np.nan)
    return s.std(axis=0, ddof=1) / np.sqrt(s.shape[0])


def n0_bh_footnote(hardened, cl_ac, cl_bd=None, cl_ad=None, cl_bc=None, literal: bool = False):
    """N0 of a singly hardened estimator x^BH = (x̂ − N^x R^{xy} ŷ)/(1 − N^x N^y (R^{xy})²)
    on a foreground map (the paper's §5 footnote), on the working grid:

        N0_fg,BH = [N0^xx_fg + (N^x R^xy)² N0^yy_fg − 2 N^x R^xy N0^xy_fg] / [1 − N^x N^y (R^xy)²]²

    with N^x R^{xy} and N^y R^{yx} the off-diagonal entries of the response matrix and
    N0^{..}_fg the plain estimators' Gaussian N0 with the foreground power. With
    ``literal`` the footnote as printed: N^y (the contaminant's noise with the filter
    power) in place of N0^{yy}_fg (equal only when the foreground power is the filter's).
    """
    if len(hardened.contaminants) != 1:
        raise ValueError("the footnote formula is for one contaminant; use n0_work")
    x, y = hardened.primary, hardened.contaminants[0]
    m = hardened.response_matrix
    m01, m10 = m[0, 1], m[1, 0]
    den = 1.0 - m01 * m10
    sp = dict(cl_ac=cl_ac, cl_bd=cl_ac if cl_bd is None else cl_bd,
              cl_ad=cl_ac if cl_ad is None else cl_ad, cl_bc=cl_ac if cl_bc is None else cl_bc)
    nxx = x.n0_work(x, **sp)
    nxy = x.n0_work(y, **sp)
    nyy = y.n0_work(y) if literal else y.n0_work(y, **sp)
    out = np.zeros_like(nxx)
    ok = hardened._all_defined
    out[ok] = (nxx + m01**2 * nyy - 2 * m01 * nxy)[ok] / den[ok] ** 2
    return out


def amplitude_weights(pair) -> np.ndarray:
    """Diagonal GLS weights n_L / (N^{AB}_L N^{CD}_L) (mode count over the K noise of the
    primary normalisations): the Gaussian C^KK variance ∝ (N0)²/n_L up to a constant."""
    def prim(e):
        return getattr(e, "primary", e)

    nab = pair.binner.bin(prim(pair.est["ab"]).norm_work)
    ncd = pair.binner.bin(prim(pair.est["cd"]).norm_work)
    return pair.binner.counts / (nab * ncd)


def delta_amplitude(dclkk, template, weights=None, cov=None) -> float:
    """GLS amplitude of ``dclkk`` against ``template`` (binned C^KK shape):
    (tᵀ C⁻¹ Δ)/(tᵀ C⁻¹ t) with ``cov``, or diagonal ``weights`` (default uniform)."""
    d, t = np.asarray(dclkk, float), np.asarray(template, float)
    if cov is not None:
        ci = np.linalg.inv(np.asarray(cov, float))
        return float(t @ ci @ d / (t @ ci @ t))
    w = np.ones_like(t) if weights is None else np.asarray(weights, float)
    return float(np.sum(w * t * d) / np.sum(w * t * t))


def delta_amplitudes(spectra: dict, template, weights) -> dict:
    """ΔA_kSZ of a component (``spectra`` of :func:`component_spectra`) against the binned
    ``template`` with diagonal ``weights``: ``delta_A`` of the mean, ``delta_A_samples``
    per sky."""
    return {"delta_A": delta_amplitude(spectra["dclkk"], template, weights),
            "delta_A_samples": np.array([delta_amplitude(x, template, weights)
                                         for x in spectra["samples"]])}


def sample_distribution(samples) -> dict:
    """The per-sky distribution of a quantity (``docs/foregrounds.md``, "Convergence"):
    ``n``, ``mean``, ``sem`` (:func:`sem`), ``median``, ``p16``, ``p84`` (percentiles,
    linear interpolation) and ``max_share`` = max_i |x_i| / Σ_i |x_i|, the largest
    fraction of the sum that one sky carries (1 for a single sky)."""
    x = np.asarray(samples, float).ravel()
    if x.size == 0:
        raise ValueError("no samples")
    a = np.abs(x)
    p16, med, p84 = np.percentile(x, [16.0, 50.0, 84.0])
    return {"n": int(x.size), "mean": float(x.mean()), "sem": float(sem(x[:, None])[0]),
            "median": float(med), "p16": float(p16), "p84": float(p84),
            "max_share": float(a.max() / a.sum()) if a.sum() > 0 else float("nan")}
