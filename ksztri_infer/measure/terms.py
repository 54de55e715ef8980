"""One simulation of each bias term (``docs/measurement.md``, "Bias terms").

Each task is a picklable callable ``task(idx)`` that draws simulation ``idx`` of its set,
builds every K combination it needs from filtered leg maps (:class:`~.kspectra.KPair`)
and writes one small ``.npz`` to its :class:`~.cache.ResultCache`; a finished index is
skipped. With s, s' = simulations idx and idx + 1 (part "a") and d the data:

* :class:`SimTerms` — mean field samples K(s, s) (compact modes, per split pair and
  coadd), MCN0 = C[K(s,s'),K(s,s')] + C[K(s,s'),K(s',s)], and, given the data,
  RDN0 = C[K(d,s),K(d,s)] + C[K(s,d),K(d,s)] + C[K(d,s),K(s,d)] + C[K(s,d),K(s,d)] − MCN0,
  each for the cross-split (C^×) and the coadd ("auto") spectra;
* :class:`MeanFieldSubtractedSpectrum` — C[K(s,s) − K̄₁, K(s,s) − K̄₂] of an injection or
  covariance simulation (the two mean-field halves of :class:`SimTerms`), optionally with
  the simulation's own realisation-dependent N0 (``covariance.n0``): :class:`SemiAnalyticN0`
  (the semi-analytic RDN0 from its split powers) or :class:`MonteCarloN0` (the four-term
  combination over its own independent simulation pairs, the simulation playing the data);
* :class:`TransferInjection` — the response to an injected modulation: maps m·g·sqrt(1+τ)
  and m·g (the same g), K difference ΔK = K(x) − K(x₀) (the N0 and mean field of g cancel
  exactly), for two independent g₁, g₂ modulated by the same τ; the cross-spectrum
  C[ΔK^{AB}(g₁), ΔK^{CD}(g₂)] has no g-noise × τ term (an auto-spectrum of ΔK would carry
  one, ~n_L/n_band of C^ττ, independent of the τ amplitude); saved with the binned realised
  power P_L of m²τ, the modulation the masked K sees: E[C[ΔK, ΔK'] | τ] = T_L P_L, so
  T_L = ⟨C[ΔK, ΔK'] / P_L⟩ carries no cosmic variance of τ (E P_L ≈ w4 C^ττ_L);
* :class:`LensingN1` — MC-N1 = C[K(S₁,S₂),K(S₁,S₂)] + C[K(S₁,S₂),K(S₂,S₁)] minus the same
  with S₂ lensed by an independent φ' (coadd spectra of one noise-free map).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cache import ResultCache
from .kspectra import Filtered, KPair
from .semianalytic import semi_analytic_rdn0

__all__ = [
    "SimTerms",
    "MeanFieldSubtractedSpectrum",
    "SemiAnalyticN0",
    "MonteCarloN0",
    "LensingN1",
    "MeanField",
    "TransferInjection",
]


def _grid_id(geometry):
    """The grid's part of a fingerprint: ``res_yx`` on the flat grid (the expression the
    cached flat results were keyed with), ``grid_key`` on the sphere (``docs/sphere.md``)."""
    if getattr(geometry, "kernel_form", "cartesian") == "casimir":
        return geometry.grid_key
    return geometry.res_yx


def _mcn0(pair: KPair, x: Filtered, y: Filtered):
    X12, X21 = pair.kset_pair("ab", x, y)
    Y12, Y21 = (X12, X21) if pair.same_cd else pair.kset_pair("cd", x, y)
    cross = pair.cross(X12, Y12) + pair.cross(X12, Y21)
    k12, k21, l12, l21 = pair.kcoadd_both(x, y)
    auto = pair.auto(k12, l12) + pair.auto(k12, l21)
    return cross, auto


def _four_terms(pair: KPair, d: Filtered, s: Filtered):
    """C[K(d,s),K(d,s)] + C[K(s,d),K(d,s)] + C[K(d,s),K(s,d)] + C[K(s,d),K(s,d)]."""
    Xds, Xsd = pair.kset_pair("ab", d, s)
    Yds, Ysd = (Xds, Xsd) if pair.same_cd else pair.kset_pair("cd", d, s)
    cross = pair.cross(Xds, Yds) + pair.cross(Xsd, Yds) + pair.cross(Xds, Ysd) + pair.cross(Xsd, Ysd)
    kds, ksd, lds, lsd = pair.kcoadd_both(d, s)
    auto = pair.auto(kds, lds) + pair.auto(ksd, lds) + pair.auto(kds, lsd) + pair.auto(ksd, lsd)
    return cross, auto


@dataclass
class SimTerms:
    """Mean-field samples, MCN0 and (with ``data``) RDN0 of simulation ``idx``.

    s is simulation idx and s' — its MCN0 partner — simulation idx + 1 of the same set
    (the pairs (i, i+1) share one simulation with each neighbour: the MCN0 average stays
    unbiased, and a worker running consecutive indices draws each simulation once: the
    filtered s' is kept for the next index).
    """

    pair: KPair
    sims: object
    cache: ResultCache
    data: Filtered | None = None

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_next", None)  # the kept simulation stays in its process
        return state

    def _filtered(self, idx: int) -> Filtered:
        kept = self.__dict__.pop("_next", None)
        if kept is not None and kept[0] == idx:
            return kept[1]
        return self.pair.filter(self.sims.splits(idx, "a"), f"s[{idx}]")

    def __call__(self, idx: int) -> None:
        if self.cache.has(idx):
            return
        p = self.pair
        s = self._filtered(idx)
        s2 = self._filtered(idx + 1)
        self._next = (idx + 1, s2)
        out = {}
        out["mf_ab"] = p.pairs_array(p.kset("ab", s, s))
        out["mfc_ab"] = p.kcoadd("ab", s, s)
        if not p.same_cd:
            out["mf_cd"] = p.pairs_array(p.kset("cd", s, s))
            out["mfc_cd"] = p.kcoadd("cd", s, s)
        mc_x, mc_a = _mcn0(p, s, s2)
        out["mcn0_cross"], out["mcn0_auto"] = mc_x, mc_a
        if self.data is not None:
            f_x, f_a = _four_terms(p, self.data, s)
            out["rdn0_cross"], out["rdn0_auto"] = f_x - mc_x, f_a - mc_a
        self.cache.save(idx, **out)


class MeanField:
    """Mean-field halves K̄₁ (even indices) and K̄₂ (odd) from :class:`SimTerms` results.

    Subtracting independent halves from the two K's of a spectrum leaves no 1/N noise
    bias: E C[K − K̄₁, K − K̄₂] = C[K, K] − C[⟨K⟩, ⟨K⟩].
    """

    def __init__(self, pair: KPair, records: list):
        if len(records) < 2:
            raise ValueError("the mean field needs at least 2 simulations")
        self.pair = pair
        self.halves = []
        for half in (records[0::2], records[1::2]):
            mf = {
                "ab": np.mean([r["mf_ab"] for r in half], axis=0),
                "abc": np.mean([r["mfc_ab"] for r in half], axis=0),
            }
            if not pair.same_cd:
                mf["cd"] = np.mean([r["mf_cd"] for r in half], axis=0)
                mf["cdc"] = np.mean([r["mfc_cd"] for r in half], axis=0)
            else:
                mf["cd"], mf["cdc"] = mf["ab"], mf["abc"]
            self.halves.append(mf)

    def subtracted(self, x: Filtered):
        """(X − K̄₁, Y − K̄₂) split sets and (K̄ coadd-subtracted) coadd K's of map set x."""
        p = self.pair
        X = p.kset("ab", x, x)
        Y = X if p.same_cd else p.kset("cd", x, x)
        m1, m2 = self.halves
        Xs = p.minus(X, m1["ab"])
        Ys = p.minus(Y, m2["cd"])
        kx = p.kcoadd("ab", x, x)
        ky = kx if p.same_cd else p.kcoadd("cd", x, x)
        return Xs, Ys, kx - m1["abc"], ky - m2["cdc"], X, Y, kx, ky

    def spectra(self, x: Filtered) -> dict:
        """Mean-field-subtracted and raw (unsubtracted) cross and auto spectra of x."""
        p = self.pair
        Xs, Ys, kxs, kys, X, Y, kx, ky = self.subtracted(x)
        return {
            "cross": p.cross(Xs, Ys),
            "auto": p.auto(kxs, kys),
            "cross_nomf": p.cross(X, Y),
            "auto_nomf": p.auto(kx, ky),
        }


@dataclass
class SemiAnalyticN0:
    """The realisation-dependent N0 of one map set through the semi-analytic route
    (:func:`~.semianalytic.semi_analytic_rdn0`): the set's own smoothed 2D split powers in
    place of the data's, ``model`` the simulations' spectra. Three normalisations; saved as
    ``rdn0_cross`` (``cross_only``) or ``rdn0_auto``."""

    model: dict
    w2: float
    w4: float
    cross_only: bool
    sigma_pix: float

    def key(self) -> dict:
        """What the result depends on beyond the simulation set and the estimators."""
        return {
            "kind": "semi_analytic",
            "model": {f"{a}|{b}": v for (a, b), v in sorted(self.model.items())},
            "w2": float(self.w2),
            "w4": float(self.w4),
            "cross_only": bool(self.cross_only),
            "smooth_2d_pixels": float(self.sigma_pix),
        }

    def __call__(self, pair: KPair, maps: dict, x: Filtered, idx: int) -> dict:
        n0 = semi_analytic_rdn0(pair, maps, self.model, self.w2, self.w4, self.cross_only, self.sigma_pix)
        return {"rdn0_cross" if self.cross_only else "rdn0_auto": n0}


@dataclass
class MonteCarloN0:
    """The realisation-dependent N0 of one map set x (playing the data) by Monte Carlo:
    over ``n_pairs`` simulation pairs (s_j, s'_j) of ``sims`` — streams (set, idx, j, part),
    independent of x and of each other —

        RDN0(x) = (1/n) Σ_j [ four terms(x, s_j) − MCN0(s_j, s'_j) ]

    (the combination :class:`SimTerms` forms for the data). Saves ``rdn0_cross``,
    ``rdn0_auto`` and the per-pair samples ``rdn0_cross_pairs``, ``rdn0_auto_pairs``."""

    sims: object
    n_pairs: int

    def key(self) -> dict:
        return {"kind": "monte_carlo", "sims": self.sims.fingerprint(), "n_pairs": int(self.n_pairs)}

    def __call__(self, pair: KPair, maps: dict, x: Filtered, idx: int) -> dict:
        xs, au = [], []
        for j in range(self.n_pairs):
            s = pair.filter(self.sims.splits(idx, "a", sub=j), "s")
            s2 = pair.filter(self.sims.splits(idx, "b", sub=j), "s'")
            f_x, f_a = _four_terms(pair, x, s)
            m_x, m_a = _mcn0(pair, s, s2)
            xs.append(f_x - m_x)
            au.append(f_a - m_a)
        xs, au = np.array(xs), np.array(au)
        return {
            "rdn0_cross": xs.mean(axis=0),
            "rdn0_auto": au.mean(axis=0),
            "rdn0_cross_pairs": xs,
            "rdn0_auto_pairs": au,
        }


@dataclass
class MeanFieldSubtractedSpectrum:
    """Cross and auto spectra of one (injection or covariance) simulation, mean field
    removed with the two halves; with ``n0`` (:class:`SemiAnalyticN0`,
    :class:`MonteCarloN0`) also the simulation's own realisation-dependent N0."""

    meanfield: MeanField
    sims: object
    cache: ResultCache
    n0: SemiAnalyticN0 | MonteCarloN0 | None = None

    def __call__(self, idx: int) -> None:
        if self.cache.has(idx):
            return
        p = self.meanfield.pair
        maps = self.sims.splits(idx, "a")
        x = p.filter(maps, "sim")
        spec = self.meanfield.spectra(x)
        out = {"cross": spec["cross"], "auto": spec["auto"]}
        if self.n0 is not None:
            out.update(self.n0(p, maps, x, idx))
        self.cache.save(idx, **out)


@dataclass
class LensingN1:
    """MC-N1 of one lensed simulation triple (module doc)."""

    pair: KPair
    sims: object
    cache: ResultCache

    def __call__(self, idx: int) -> None:
        if self.cache.has(idx):
            return
        p = self.pair
        f1 = p.filter(self.sims.splits(idx, "1"), "S1")
        f2 = p.filter(self.sims.splits(idx, "2"), "S2")
        f2p = p.filter(self.sims.splits(idx, "2'"), "S2'")

        def both(x, y):
            k12, k21, l12, l21 = p.kcoadd_both(x, y)
            return p.auto(k12, l12) + p.auto(k12, l21)

        self.cache.save(idx, n1=both(f1, f2) - both(f1, f2p))


@dataclass
class TransferInjection:
    """One injection of the transfer measurement (module doc): noise-free patchy-kSZ
    maps with and without the modulation, same g, masked like the data."""

    pair: KPair
    geometry: object
    mask: np.ndarray
    cl_pksz: np.ndarray
    cl_tautau: np.ndarray
    seed: int
    cache: ResultCache

    def fingerprint(self) -> str:
        from .simsets import _digest

        return _digest(
            "transfer-cross-g-tau-power",
            self.seed,
            self.geometry.shape,
            _grid_id(self.geometry),
            self.mask,
            self.cl_pksz,
            self.cl_tautau,
        )

    def tau_map(self, idx: int) -> np.ndarray:
        """The injected τ of injection ``idx`` (real space, dimensionless)."""
        from ..seeding import stream

        g = self.geometry
        return g.harm2map(
            g.gaussian_harm(self.cl_tautau, stream(self.seed, "transfer", int(idx), "tau"), "cl_tautau")
        )

    def maps(self, idx: int, g_part: str = "g", tau: np.ndarray | None = None):
        """Harmonic maps {variant: [x]} and {variant: [x₀]} of injection ``idx``: the τ of
        the index (``tau``: that map, already drawn), the Gaussian g of stream ``g_part``."""
        from ..seeding import stream
        from ..sky.ksz import modulate

        g = self.geometry
        gk = g.harm2map(g.gaussian_harm(self.cl_pksz, stream(self.seed, "transfer", int(idx), g_part),
                                        "cl_pksz"))
        tau = self.tau_map(idx) if tau is None else tau
        x = g.map2harm(modulate(gk, tau) * self.mask)
        x0 = g.map2harm(gk * self.mask)
        vs = self.pair.variants
        return {v: [x] for v in vs}, {v: [x0] for v in vs}

    def tau_power(self, tau: np.ndarray) -> np.ndarray:
        """The binned realised power P_L of m²τ (the pair's L bins, Re[a a*]/A as every
        spectrum; E P_L ≈ w4 C^ττ_L for the flat injected C^ττ)."""
        p = self.pair
        h = self.geometry.map2harm(self.mask**2 * tau, check=False)
        if p.work is not self.geometry:
            h = self.geometry.transfer_harm(h, p.work)
        t = p.modes.take(h)
        return p.auto(t, t)

    def _delta_k(self, idx: int, g_part: str, tau: np.ndarray | None = None):
        p = self.pair
        mx, mx0 = self.maps(idx, g_part, tau)
        fx, fx0 = p.filter(mx, "inj"), p.filter(mx0, "inj0")
        dk = p.kcoadd("ab", fx, fx) - p.kcoadd("ab", fx0, fx0)
        dl = dk if p.same_cd else p.kcoadd("cd", fx, fx) - p.kcoadd("cd", fx0, fx0)
        return dk, dl

    def __call__(self, idx: int) -> None:
        if self.cache.has(idx):
            return
        p = self.pair
        tau = self.tau_map(idx)
        dk1, _ = self._delta_k(idx, "g", tau)
        _, dl2 = self._delta_k(idx, "g2", tau)
        self.cache.save(idx, response=p.auto(dk1, dl2), tau_power=self.tau_power(tau))
