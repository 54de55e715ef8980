"""Analytic shot-noise (Poisson) trispectrum of point sources through the K estimator.

``docs/foregrounds.md``, "The Poisson trispectrum through the K filter". A source of flux
S_ν (Jy) at x adds Σ_ν w^X_ν(ℓ) u_ν S_ν e^{−il·x} to the beam-deconvolved ILC map of leg X
(weights w^X, u_ν the μK_CMB per Jy/sr of channel ν). For Poisson sources the connected
four-point function is flat,

    ⟨T^A_l1 T^B_l2 T^C*_l3 T^D*_l4⟩_c = A δ_{l1+l2, l3+l4} ∫ dS dN/dS s^A(l1) s^B(l2) s^C(l3) s^D(l4),

so ⟨K^{AB}_L K^{CD*}_L⟩_c / A = ∫ dS dN/dS R^{AB}[s](L) R^{CD}[s](L), with R^{AB}[s] the
response of the (unit-normalised, possibly hardened) estimator to the mode coupling
f = s^A(l) s^B(L − l): for ℓ-independent s this is s^A s^B N^{AB}_L ∫ W^A_l W^B_{L−l}, the
``T × [N_L ∫ W_l W_{L−l}]²`` of a flat trispectrum T. The per-source SED scatter (radio
spectral index; dusty β and T_d) enters through the fourth moments E[r_ν1 r_ν2 r_ν3 r_ν4]
of the flux ratios r_ν = S_ν/S_ref, by Gauss–Hermite quadrature; the counts through
∫_{S < S_cut} S⁴ dN/dS. The response is bilinear, so the channel pairs (ν, ν') are
computed once (n_channels² responses per estimator, :func:`channel_responses`) and
contracted with the moments (:func:`population_dclkk`).

Either backend: the responses are the estimators' ``response_work`` on their working
grid, so on the sphere (CAR) R is the full-sky Wigner-3j sum and ΔC_L = M4 R^AB R^CD per
steradian of sources holds as it is (``docs/sphere.md``, "Foreground templates on the sphere").

This is the package's one Poisson trispectrum: the foreground templates call
:func:`poisson_dclkk` (a measurement's estimator pair, binned by the pair's binner), the
Fisher forecast :func:`estimator_dclkk` (one estimator's auto spectrum, unbinned on its
working grid; ``docs/forecast.md``, "Signal and contaminants").
"""

from __future__ import annotations

import numpy as np

from ..estimator import kernels as kn
from ..estimator.base import array_token
from ..seds import mbb_flux_ratio, uk_per_jy_sr

__all__ = ["PoissonPopulation", "mask_moment_sr", "leg_responses", "channel_responses", "population_dclkk",
           "poisson_dclkk", "estimator_dclkk"]


class PoissonPopulation:
    """Counts (:class:`~ksztri_infer.sky.sources.PowerLawCounts`) at ``nu_ref`` and SED
    quadrature nodes: ``ratios(freqs)`` → (weights (q,), r (q, n_channels))."""

    def __init__(self, name, counts, nu_ref, ratio_fn, nodes_w):
        self.name, self.counts, self.nu_ref = name, counts, float(nu_ref)
        self._ratio_fn, self._w = ratio_fn, np.asarray(nodes_w, float)

    def ratios(self, freqs):
        return self._w, np.stack([self._ratio_fn(float(f)) for f in freqs], axis=1)

    def moment4(self, s_cut_jy=None) -> float:
        """∫_{S_ref < S_cut} S_ref⁴ dN/dS dS (Jy⁴/sr); 1 for a catalogue (weights hold it)."""
        if self.counts is None:
            return 1.0
        return self.counts.moment(4, hi=s_cut_jy)

    @classmethod
    def from_catalog(cls, sim, name: str, catalog, mask, geometry) -> PoissonPopulation:
        """One drawn catalogue as a "population": nodes are its sources, with weights
        m(x_k)⁴ S_k⁴ / ∫ m⁴ dΩ, so that the prediction is the realised trispectrum of that
        masked sky (divided by w4, as the simulated ΔC is). ``geometry``: the catalogue's
        map grid (either backend), :func:`mask_moment_sr` gives ∫ m⁴ dΩ."""
        pop = getattr(sim, name)
        m = np.asarray(mask, float).ravel()[catalog.pix]
        w = (m**4) * catalog.s_ref**4 / mask_moment_sr(geometry, mask, 4)

        def fn(nu, p=pop, c=catalog):
            return p.flux(c, nu) / c.s_ref

        return cls(name, None, pop.nu_ref, fn, w)

    @classmethod
    def from_simulator(cls, sim, name: str, nodes: int = 12) -> PoissonPopulation:
        """The simulator's radio or dusty population (its counts and SED scatter)."""
        return cls.from_population(name, getattr(sim, name), nodes)

    @classmethod
    def from_population(cls, name: str, pop, nodes: int = 12) -> PoissonPopulation:
        """A radio (``name`` "radio": :class:`~ksztri_infer.sky.sources.RadioPopulation`) or
        dusty ("dusty": :class:`~ksztri_infer.sky.sources.DustyPopulation`) population, its
        SED scatter by Gauss–Hermite quadrature with ``nodes`` nodes per scattered parameter
        (radio: α; dusty: β and ln T_d, ``nodes``² nodes)."""
        z, w = np.polynomial.hermite_e.hermegauss(nodes)
        w = w / w.sum()
        if name == "radio":
            alpha = pop.alpha_mean + pop.alpha_std * z

            def fn(nu, a=alpha, ref=pop.nu_ref):
                return (nu / ref) ** a

            return cls(name, pop.counts, pop.nu_ref, fn, w)
        if name == "dusty":
            beta = ((pop.beta_mean + pop.beta_std * z[:, None]) * np.ones((1, nodes))).ravel()
            td = (pop.td_mean * np.exp(pop.td_lnstd * z[None, :]) * np.ones((nodes, 1))).ravel()
            ww = (w[:, None] * w[None, :]).ravel()

            def fn(nu, b=beta, t=td, ref=pop.nu_ref):
                return mbb_flux_ratio(nu, ref, b, t)

            return cls(name, pop.counts, pop.nu_ref, fn, ww)
        raise ValueError(f"unknown population {name!r}; use 'radio' or 'dusty'")


def mask_moment_sr(geometry, mask, n: int) -> float:
    """∫ m(x)^n dΩ (sr) of a mask on ``geometry``: A · w_n on a flat patch of area A (w_n
    the pixel mean), 4π · w_n on the sphere (w_n = Σ_i a_i m_i^n / 4π, ``docs/sphere.md``)."""
    full = 4 * np.pi if geometry.kernel_form == "casimir" else geometry.area
    return full * geometry.wn(mask, n)


def leg_responses(ilc_weights: dict, freqs) -> dict:
    """a^X_ν(ℓ) = w^X_ν(ℓ) u_ν (μK_CMB per Jy/sr) per variant: shape (n_channels, n_ell)."""
    u = np.array([float(uk_per_jy_sr(f)) for f in freqs])
    return {v: np.asarray(w, float) * u[:, None] for v, w in ilc_weights.items()}


def _terms(est):
    return est._terms() if hasattr(est, "_terms") else [(1.0, est)]


def channel_responses(est, work, a_a, a_b=None) -> np.ndarray:
    """R_{νν'}(L): response of ``est`` (plain or hardened K, unit-normalised) to the mode
    coupling f = a_ν(l) b_ν'(L−l), with a = ``a_a``, b = ``a_b`` (default a) the legs'
    per-channel responses (n_channels, n_ell) of :func:`leg_responses`; on ``work`` (the
    estimator's working grid), shape (n, n, *work.hshape)."""
    def factor(x):  # the leg response on the factor grid (flat: every mode; sphere: per ℓ)
        return kn.Factor(f"s[{array_token(x)}]", work.spectrum_on_factors(x))

    fa = [factor(x) for x in a_a]
    fb = fa if a_b is None else [factor(x) for x in a_b]
    n = len(fa)
    out = np.zeros((n, n) + work.hshape)
    for i in range(n):
        for j in range(n):
            coupling = (kn.Term(fa[i], fb[j]),)
            out[i, j] = sum(c * sub.response_work(coupling) for c, sub in _terms(est)).real
    return out


def _pair_responses(pair, e: str, a_legs: dict) -> np.ndarray:
    """R^e_{νν'}(L) = response of estimator e to f = a^A_ν(l) a^B_ν'(L−l): (n, n, *work)."""
    va, vb = pair.variant[(e, "a")], pair.variant[(e, "b")]
    return channel_responses(pair.est[e], pair.work, a_legs[va], None if vb == va else a_legs[vb])


def population_dclkk(populations, freqs, r_ab, r_cd, s_cut_jy=None) -> dict:
    """Unbinned ΔC_L^KK per population (module doc) from the channel responses of the two
    estimators (:func:`channel_responses`): M4 Σ E[r_ν1 r_ν2 r_ν3 r_ν4] R^AB_ν1ν2 R^CD_ν3ν4,
    on the responses' grid. ``s_cut_jy``: the flux cut at each population's ν_ref (Jy; one
    number, or a dict by population name; None: no cut)."""
    out = {}
    for pop in populations:
        w, r = pop.ratios(freqs)
        cut = s_cut_jy.get(pop.name) if isinstance(s_cut_jy, dict) else s_cut_jy
        mom = pop.moment4(cut) * np.einsum("q,qi,qj,qk,ql->ijkl", w, r, r, r, r)
        out[pop.name] = np.einsum("ijkl,ij...,kl...->...", mom, r_ab, r_cd)
    return out


def poisson_dclkk(pair, a_legs: dict, freqs, populations, s_cut_jy=None) -> dict:
    """Binned analytic ΔC_L^KK per population (module doc) for a KPair; ``a_legs`` from
    :func:`leg_responses`; ``s_cut_jy`` the flux cut at each population's ν_ref (one
    number, or a dict by population name; None: no cut)."""
    r_ab = _pair_responses(pair, "ab", a_legs)
    r_cd = r_ab if pair.same_cd else _pair_responses(pair, "cd", a_legs)
    dc = population_dclkk(populations, freqs, r_ab, r_cd, s_cut_jy)
    return {name: pair.binner.bin(v) for name, v in dc.items()}


def estimator_dclkk(est, a, freqs, populations, s_cut_jy=None, responses=None) -> dict:
    """Unbinned ΔC_L^KK per population of one estimator's auto spectrum (legs A = B with
    per-channel responses ``a``, (n_channels, n_ell) of :func:`leg_responses`), on the
    estimator's working grid; ``s_cut_jy`` as in :func:`population_dclkk`; ``responses``
    the :func:`channel_responses` of ``est`` to ``a`` when already computed."""
    r = channel_responses(est, est.work, a) if responses is None else responses
    return population_dclkk(populations, freqs, r, r, s_cut_jy)
