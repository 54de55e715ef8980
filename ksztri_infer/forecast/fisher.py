"""Fisher forecasts for C_L^KK with the measurement's estimator, filter and templates.

``docs/forecast.md``. The chain, one function each:

1. :func:`channel_covariance` — the analytic sky (lensed CMB, patchy + late kSZ, tSZ,
   clustered CIB, radio and dusty Poisson sources below the flux cut; the simulator's
   default models, ``docs/forecast.md`` ("Total power through the ILC")) plus each
   channel's beam-deconvolved noise.
2. :func:`flux_cut` — the detection threshold: ``snr`` × the matched-filter noise of the
   detection channel, iterated with the residual source power it leaves.
3. :func:`total_power` — harmonic ILC weights (``ksztri_infer.preprocess.ilc``), the ILC
   map's C^tot, its split-common part S and per-split noise N_split.
4. :func:`kk_noise` — the Gaussian noise of C^KK from the estimator's analytic N0: the auto
   estimator's (C + N0)², or the cross-split estimator's tr(QΣQΣ) with its 1/m noise terms
   (``docs/forecast.md`` ("Cross-split noise")).
5. :func:`gaussian_covariance` — Cov_b = 2 V_b / (f_sky N_modes,b).
6. :func:`poisson_trispectrum_clkk`, :func:`lensing_clkk` — contaminant templates.
7. :func:`run_forecast` — templates and their derivatives (step checked to converge),
   priors, the τ and D_3000 terms, the Fisher matrix, marginalised σ and S/N.

Everything is self-contained here (the Poisson trispectrum included), so it does not
depend on the simulation-based foreground templates.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..estimator import EstimatorSpec, KEstimator, build_k_estimator
from ..estimator.lensing import LensingEstimator
from ..flatsky import Binner, FlatSkyGeometry, fourier_mask, gaussian_beam
from ..preprocess.ilc import HarmonicILC, ILCChannel
from ..seds import T_CMB, cib_sed_cmb, mbb_flux_ratio, radio_flux_ratio, tsz_sed, uk_per_jy_sr
from .experiment import Experiment

__all__ = [
    "SkyComponents", "sky_components", "channel_covariance", "matched_filter_sigma_jy", "flux_cut",
    "TotalPower", "total_power", "forecast_geometry", "build_estimator", "pairing_terms",
    "cross_split_variance", "kk_noise", "mode_counts", "gaussian_covariance",
    "poisson_trispectrum_clkk", "lensing_clkk", "derivative", "fisher_matrix",
    "marginalise", "Forecast", "run_forecast", "forecast_table",
]

DETECT_LMAX = 15000


# ----------------------------------------------------------------------------- sky
@dataclass
class SkyComponents:
    """Analytic sky spectra and source populations (μK², ℓ-indexed, unbeamed)."""

    lmax: int
    cmb: np.ndarray
    ksz: np.ndarray           # patchy (forecast fiducial) + late-time kSZ
    cl_y: np.ndarray          # tSZ C^yy
    cl_cib: np.ndarray        # clustered CIB at cib_ref
    cib: dict                 # nu_ref_ghz, beta, t_cib
    radio: object             # RadioPopulation
    dusty: object             # DustyPopulation
    cl_pp: np.ndarray
    cl_grad: np.ndarray


def sky_components(lmax: int, cl_ksz: np.ndarray) -> SkyComponents:
    """The simulator's default foreground models (``ksztri_infer/sky/data/default_sky.yaml``).

    tSZ: the cluster population's Poisson C^yy (D_3000 = 3.42 μK² at 143 GHz); clustered
    CIB: C_ℓ ∝ ℓ^−1.2 (D_3000 = 4.9 μK² at 148 GHz) with the modified-blackbody SED; radio
    and dusty Poisson counts dN/dS as in :mod:`ksztri_infer.sky.sources` (radio: S^−2.1
    steepening to S^−2.5 above 50 mJy, D_3000 = 3.1 μK² below 15 mJy at 148 GHz; dusty:
    S^−2.6 up to 50 mJy, D_3000 = 7 μK² at 150 GHz).
    """
    from ..sky.cmb import cmb_spectra
    from ..sky.ksz import d_to_cl
    from ..sky.schema import load_config
    from ..sky.sources import DustyPopulation, RadioPopulation
    from ..sky.tsz import ClusterPopulation

    lmax = int(lmax)
    cfg = load_config(None)["components"]
    spec = cmb_spectra()
    if spec.lmax < lmax:
        raise ValueError(f"lmax = {lmax} is beyond the CMB table's ℓ_max = {spec.lmax}")
    ell = np.arange(lmax + 1, dtype=float)
    ts = cfg["tsz"]
    clusters = ClusterPopulation.from_d3000(
        ts["d3000"], ts["nu_ref_ghz"], y_min=ts["y_min_arcmin2"], y_max=ts["y_max_arcmin2"],
        slope=ts["slope"], y_cut=ts["y_cut_arcmin2"], theta_pivot=ts["theta_pivot_arcmin"],
        y_pivot=ts["y_pivot_arcmin2"], theta_slope=ts["theta_slope"],
        theta_scatter=ts["theta_scatter"])
    l_s = np.unique(np.concatenate([np.geomspace(1, lmax, 300), [lmax]]))
    cl_y = np.interp(ell, l_s, clusters.cl_y(l_s))
    cl_y[0] = 0.0
    r = cfg["radio"]
    radio = RadioPopulation.from_d3000(
        r["d3000"], r["nu_ref_ghz"], r["slope"], r["s_min_mjy"] * 1e-3, r["s_max_mjy"] * 1e-3,
        None if r["s_cal_mjy"] is None else r["s_cal_mjy"] * 1e-3,
        s_break=None if r["s_break_mjy"] is None else r["s_break_mjy"] * 1e-3,
        slope_bright=r["slope_bright"], alpha_mean=r["alpha_mean"], alpha_std=r["alpha_std"])
    d = cfg["dusty"]
    dusty = DustyPopulation.from_d3000(
        d["d3000"], d["nu_ref_ghz"], d["slope"], d["s_min_mjy"] * 1e-3, d["s_max_mjy"] * 1e-3,
        None if d["s_cal_mjy"] is None else d["s_cal_mjy"] * 1e-3, beta_mean=d["beta_mean"],
        beta_std=d["beta_std"], td_mean=d["td_mean"], td_lnstd=d["td_lnstd"])
    cc = cfg["cib_clustered"]
    cl_cib = np.zeros(lmax + 1)
    cl_cib[1:] = (ell[1:] / 3000.0) ** cc["index"] * d_to_cl(np.array([3000.0]),
                                                              np.array([cc["d3000"]]))[0]
    ksz = np.zeros(lmax + 1)
    k = np.asarray(cl_ksz, float)[: lmax + 1]
    ksz[: k.size] = k
    return SkyComponents(lmax, np.array(spec["tt_lensed"][: lmax + 1], float), ksz, cl_y, cl_cib,
                         dict(nu_ref_ghz=cc["nu_ref_ghz"], beta=cc["beta"], t_cib=cc["t_cib"]),
                         radio, dusty, np.array(spec["pp"][: lmax + 1], float),
                         np.array(spec["tt_grad"][: lmax + 1], float))


def _cut_ref(pop, s_cut_det: float, nu_det: float) -> float:
    """Flux cut at the population's reference frequency for a cut at ``nu_det`` (mean SED)."""
    if _is_radio(pop):
        rho = float(radio_flux_ratio(nu_det, pop.nu_ref, pop.alpha_mean))
    else:
        rho = float(mbb_flux_ratio(nu_det, pop.nu_ref, pop.beta_mean, pop.td_mean))
    return s_cut_det / rho


def _is_radio(pop) -> bool:
    return hasattr(pop, "alpha_mean")


def _mean_sed(pop, nu) -> np.ndarray:
    """Mean-SED flux ratio S_ν/S_ref times μK/(Jy/sr): the source's temperature per Jy."""
    nu = np.asarray(nu, float)
    if _is_radio(pop):
        rho = radio_flux_ratio(nu, pop.nu_ref, pop.alpha_mean)
    else:
        rho = mbb_flux_ratio(nu, pop.nu_ref, pop.beta_mean, pop.td_mean)
    return np.asarray(rho, float) * uk_per_jy_sr(nu)


def channel_covariance(channels, sky: SkyComponents, s_cut_det: float, nu_det: float,
                       lmax: int, n_splits: int):
    """Sky (n, n, ℓ) and noise (coadd, beam-deconvolved; shared and independent parts).

    Returns ``(sky_cov, noise_indep, noise_shared, beams)``; noise arrays are (n, ℓ).
    Poisson sources enter with S_ref below the flux cut translated to each population's
    reference frequency; their cross-frequency power includes the SED scatter.
    """
    lmax = int(lmax)
    freqs = np.array([c.freq_ghz for c in channels], float)
    n = freqs.size
    f_tsz = T_CMB * 1e6 * tsz_sed(freqs)
    f_cib = cib_sed_cmb(freqs, sky.cib["nu_ref_ghz"], sky.cib["beta"], sky.cib["t_cib"])
    common = sky.cmb[: lmax + 1] + sky.ksz[: lmax + 1]
    cov = np.broadcast_to(common, (n, n, lmax + 1)).copy()
    cov += np.einsum("i,j,l->ijl", f_tsz, f_tsz, sky.cl_y[: lmax + 1])
    cov += np.einsum("i,j,l->ijl", f_cib, f_cib, sky.cl_cib[: lmax + 1])
    for pop in (sky.radio, sky.dusty):
        s_ref = _cut_ref(pop, s_cut_det, nu_det)
        p = np.array([[pop.cl_uk(a, b, s_cut=s_ref) for b in freqs] for a in freqs])
        cov += p[:, :, None]
    cov[:, :, 0] = 0.0
    beams = np.array([gaussian_beam(c.fwhm_arcmin, lmax) for c in channels])
    n_ind = np.zeros((n, lmax + 1))
    n_sh = np.zeros((n, lmax + 1))
    for i, c in enumerate(channels):
        nl = c.noise_spectrum(lmax) / np.maximum(beams[i] ** 2, 1e-300)
        (n_sh if c.shared_splits else n_ind)[i] = nl
    return cov, n_ind, n_sh, beams


def matched_filter_sigma_jy(channel, sky: SkyComponents, s_cut_det: float,
                            lmax: int = DETECT_LMAX) -> float:
    """Matched-filter flux noise (Jy) of point sources in one channel's coadd.

    σ_T^−2 = ∫ d²l/(2π)² B_l² / C^obs_l with C^obs = B² C^sky + N (beam-convolved), for a
    source of amplitude S · dT/dS (μK·sr); σ_S = σ_T / (μK per Jy/sr).
    """
    lmax = min(int(lmax), sky.lmax)
    cov, n_ind, n_sh, beams = channel_covariance([channel], sky, s_cut_det, channel.freq_ghz,
                                                 lmax, 1)
    b2 = beams[0] ** 2
    obs = b2 * cov[0, 0] + channel.noise_spectrum(lmax)
    ell = np.arange(lmax + 1, dtype=float)
    sel = ell >= 2
    inv_var = np.trapezoid(ell[sel] * b2[sel] / obs[sel], ell[sel]) / (2 * np.pi)
    return float(1.0 / np.sqrt(inv_var) / uk_per_jy_sr(channel.freq_ghz))


def flux_cut(exp: Experiment, sky: SkyComponents, n_iter: int = 6):
    """(flux cut in Jy at the detection channel, that channel, σ_S in Jy)."""
    chans = exp.instrument.channels
    det = min(chans, key=lambda c: abs(c.freq_ghz - exp.flux_cut["detect_ghz"]))
    if exp.flux_cut.get("mjy") is not None:
        s = exp.flux_cut["mjy"] * 1e-3
        return s, det, matched_filter_sigma_jy(det, sky, s)
    s = 0.015
    for _ in range(n_iter):
        sig = matched_filter_sigma_jy(det, sky, s)
        s_new = exp.flux_cut["snr"] * sig
        if abs(s_new - s) < 1e-4 * s:
            s = s_new
            break
        s = s_new
    return s, det, matched_filter_sigma_jy(det, sky, s)


# ----------------------------------------------------------------------------- ILC
@dataclass
class TotalPower:
    """The ILC map's spectra (beam-deconvolved, μK², ℓ-indexed) and what made them."""

    cl_tot: np.ndarray        # C^tot of the coadd ILC = S + N_split / m
    common: np.ndarray        # S: the part common to all splits (sky + shared-split noise)
    noise_split: np.ndarray   # N_split: one split's independent noise
    weights: np.ndarray       # (n_channel, ℓ)
    channel_names: list
    flux_cut_jy: float
    detect_channel: str
    sigma_s_jy: float
    residuals: dict           # ILC-residual power of each sky component


def total_power(exp: Experiment, sky: SkyComponents, lmax: int | None = None) -> TotalPower:
    """C^tot and the filter's spectra through the experiment's harmonic ILC."""
    lmax = int(exp.lmax if lmax is None else lmax)
    chans = exp.instrument.channels
    s_cut, det, sig = flux_cut(exp, sky)
    cov, n_ind, n_sh, beams = channel_covariance(chans, sky, s_cut, det.freq_ghz, lmax,
                                                 exp.n_splits)
    idx = np.arange(len(chans))
    tot = cov.copy()
    tot[idx, idx] += n_ind + n_sh
    tot[:, :, 0] = tot[:, :, 1]
    ilc_ch = [ILCChannel(c.name, c.freq_ghz, beams[i], c.shared_splits) for i, c in enumerate(chans)]
    ilc = HarmonicILC(ilc_ch, tot, lmax)
    w = ilc.weights(exp.ilc)
    sky_p = np.einsum("il,ijl,jl->l", w, cov, w)
    shared = np.einsum("il,il->l", w**2, n_sh)
    indep = np.einsum("il,il->l", w**2, n_ind)
    m = exp.n_splits
    common = sky_p + shared
    noise_split = m * indep
    cl_tot = common + indep
    for a in (cl_tot, common, noise_split):
        a[0] = a[1]
    freqs = np.array([c.freq_ghz for c in chans])
    res = {"noise": indep + shared,
           "tsz": np.einsum("il,i->l", w, T_CMB * 1e6 * tsz_sed(freqs)) ** 2 * sky.cl_y[: lmax + 1],
           "cib_clustered": np.einsum("il,i->l", w, cib_sed_cmb(
               freqs, sky.cib["nu_ref_ghz"], sky.cib["beta"], sky.cib["t_cib"])) ** 2
           * sky.cl_cib[: lmax + 1]}
    return TotalPower(cl_tot, common, noise_split, w, [c.name for c in chans], s_cut, det.name,
                      sig, res)


# ----------------------------------------------------------------------------- N0
def forecast_geometry(lmax: float, Lmax: float, side_deg: float = 15.0) -> FlatSkyGeometry:
    """A flat-sky grid whose Nyquist multipole exceeds lmax + Lmax (N0 does not depend on the
    patch size; the side sets only the L resolution, ``docs/forecast.md`` ("N0"))."""
    res = 10800.0 / (lmax + Lmax + 200.0)
    n = int(np.ceil(side_deg * 60.0 / res))
    n += n % 2
    return FlatSkyGeometry((n, n), res)


def build_estimator(geometry, cl_pksz, cl_tot, lmin, lmax, Lmax, hardening="none",
                    fmask=None, cl_grad=None):
    """The measurement's estimator: plain K or K hardened against lensing."""
    fm = None if fmask is None else fourier_mask(geometry, *fmask)
    spec = EstimatorSpec(lmin, lmax, Lmax, hardening, crop=True)
    return build_k_estimator(geometry, spec, cl_pksz, cl_tot, fourier_mask=fm, cl_grad=cl_grad)


def _bin_2d(geometry, field2d, edges, Lmax) -> np.ndarray:
    """Average a smooth 2D half-plane function over full-sky bins with (2L+1) weights.

    The radial profile is measured in annuli one fundamental mode wide and interpolated to
    integer L (flat below the first annulus), so bins narrower than the grid's fundamental
    mode are still defined."""
    width = float(max(geometry.fundamental))
    fine = np.arange(0.5 * width, Lmax + 1.5 * width, width)
    b = Binner(geometry, fine)
    prof = b.bin(field2d)
    ok = np.isfinite(prof) & (b.mode_centers <= Lmax)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        L = np.arange(int(np.ceil(lo)), int(np.ceil(hi)), dtype=float)
        v = np.interp(L, b.mode_centers[ok], prof[ok])
        out.append(np.sum((2 * L + 1) * v) / np.sum(2 * L + 1))
    return np.array(out)


def pairing_terms(est, common, noise_split, edges, bin_fn=None) -> dict:
    """Binned P(X, Y) = N² ∫ (W_l W_{L−l})² X_l Y_{L−l} for X, Y ∈ {S, N_split}.

    One Wick pairing of ⟨K_ij K_kl*⟩; the other pairing equals it for identical legs.
    ``bin_fn(field2d)`` bins a 2D field (default: full-sky (2L+1)-weighted bins).
    """
    z = np.zeros_like(common)
    if bin_fn is None:
        Lmax = float(edges[-1])
        def bin_fn(f):
            return _bin_2d(est.geometry, f, np.asarray(edges, float), Lmax)
    out = {}
    for key, x, y in (("SS", common, common), ("SN", common, noise_split),
                      ("NN", noise_split, noise_split)):
        out[key] = bin_fn(est.n0(cl_ac=x, cl_bd=y, cl_ad=z, cl_bc=z))
    return out


def cross_split_variance(P: dict, clkk_b: np.ndarray, m: int) -> np.ndarray:
    """Per-mode variance V_b of the cross-split C^× (``docs/forecast.md``, "Cross-split noise").

    With K_p, p = {i, j} (i ≠ j) the m(m−1)/2 split-pair estimates, complex Gaussian at each L
    with Cov(K_ij, K_kl) = C^KK + P(C_ik, C_jl) + P(C_il, C_jk), C_ik = S + δ_ik N_split,
    C^× = K† Q K with Q_pq = 4 / (m(m−1)(m−2)(m−3)) for disjoint p, q: V = tr(QΣQΣ)
    (so that Var C^×_b = 2 V_b / N_modes,b).
    """
    pairs = [(i, j) for i in range(m) for j in range(i + 1, m)]
    npair = len(pairs)
    m4 = m * (m - 1) * (m - 2) * (m - 3)
    Q = np.zeros((npair, npair))
    for a, (i, j) in enumerate(pairs):
        for b, (k, l) in enumerate(pairs):
            if len({i, j, k, l}) == 4:
                Q[a, b] = 4.0 / m4
    # number of coincident indices for each pairing: P(S + d1 N, S + d2 N)
    d_ik = np.zeros((npair, npair))
    d_jl = np.zeros((npair, npair))
    d_il = np.zeros((npair, npair))
    d_jk = np.zeros((npair, npair))
    for a, (i, j) in enumerate(pairs):
        for b, (k, l) in enumerate(pairs):
            d_ik[a, b], d_jl[a, b] = i == k, j == l
            d_il[a, b], d_jk[a, b] = i == l, j == k
    out = []
    for b in range(len(clkk_b)):
        ss, sn, nn = P["SS"][b], P["SN"][b], P["NN"][b]
        sig = (clkk_b[b] + 2 * ss + sn * (d_ik + d_jl + d_il + d_jk)
               + nn * (d_ik * d_jl + d_il * d_jk))
        qs = Q @ sig
        out.append(np.trace(qs @ qs))
    return np.array(out)


def kk_noise(est, common, noise_split, m, edges, clkk_b, estimator="cross_split", bin_fn=None):
    """(per-mode variance V_b, effective N0_b) of the binned C^KK estimate.

    ``auto``: the coadd's spectrum, V = (C + N0)² with N0 = 2 P(C^tot, C^tot) (= 2N for a
    filter matched to the true power). ``cross_split``: :func:`cross_split_variance`;
    N0_eff = sqrt(V) − C.
    """
    P = pairing_terms(est, common, noise_split, edges, bin_fn)
    clkk_b = np.asarray(clkk_b, float)
    if estimator == "auto":
        n0 = 2 * (P["SS"] + 2 * P["SN"] / m + P["NN"] / m**2)
        return (clkk_b + n0) ** 2, n0, P
    if m < 4:
        raise ValueError(f"the cross-split estimator needs ≥ 4 splits, got {m}")
    v = cross_split_variance(P, clkk_b, m)
    return v, np.sqrt(v) - clkk_b, P


def mode_counts(edges, f_sky: float = 1.0) -> np.ndarray:
    """f_sky Σ_{L in bin} (2L + 1): the number of (full-plane) modes per bin."""
    edges = np.asarray(edges, float)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        L = np.arange(int(np.ceil(lo)), int(np.ceil(hi)), dtype=float)
        out.append(f_sky * np.sum(2 * L + 1))
    return np.array(out)


def gaussian_covariance(var_per_mode, n_modes, extra=None) -> np.ndarray:
    """Cov_b = 2 V_b / N_modes,b (diagonal), plus an optional non-Gaussian ``extra`` matrix."""
    cov = np.diag(2.0 * np.asarray(var_per_mode, float) / np.asarray(n_modes, float))
    if extra is not None:
        extra = np.asarray(extra, float)
        if extra.shape != cov.shape:
            raise ValueError(f"non-Gaussian covariance has shape {extra.shape}, expected {cov.shape}")
        cov = cov + extra
    return cov


# ----------------------------------------------------------------------------- contaminants
def poisson_trispectrum_clkk(k_est, geometry, weights, channels, sky: SkyComponents,
                             s_cut_det, nu_det, cl_tot, lmin, lmax, Lmax, edges, fmask=None):
    """ΔC_L^KK of unresolved Poisson sources: Σ_pop M4_pop [N_L ∫ W_l W_{L−l} r_l r_{L−l}]².

    ``docs/forecast.md`` ("Signal and contaminants"). r_ℓ = Σ_i w_i(ℓ) dT_i/dS (mean SED, μK per
    Jy/sr) is the ILC map's response to a source of unit reference flux, M4 = ∫ S⁴ dN/dS dS
    below the flux cut (the population's counts). The integral is the K estimator's response
    to a field with coupling r_l r_{L−l}, computed exactly on the grid.
    """
    freqs = np.array([c.freq_ghz for c in channels], float)
    total = np.zeros(len(edges) - 1)
    parts = {}
    for name, pop in (("radio", sky.radio), ("dusty", sky.dusty)):
        s_ref = _cut_ref(pop, s_cut_det, nu_det)
        m4 = pop.counts.moment(4, hi=s_ref)
        r = np.einsum("il,i->l", weights, _mean_sed(pop, freqs))
        r2 = np.zeros(int(lmax) + 1)
        rr = r[: int(lmax) + 1] ** 2
        r2[: rr.size] = rr
        r2 = np.maximum(r2, 1e-300)  # K's u² must be > 0 somewhere; zeros stay negligible
        fm = None if fmask is None else fourier_mask(geometry, *fmask)
        src = KEstimator(geometry, r2, cl_tot, lmin, lmax, Lmax=Lmax, fourier_mask=fm)
        resp = _response(k_est, src)
        parts[name] = m4 * _bin_2d(geometry, resp**2, np.asarray(edges, float), float(edges[-1]))
        total += parts[name]
    return total, parts


def _response(est, other) -> np.ndarray:
    """Response (input grid) of a plain or hardened estimator to ``other``'s coupling kernel:
    N ∫ g f for plain K, Σ_j c_j N_j ∫ g_j f for a hardened one."""
    if isinstance(est, KEstimator):
        return est.response(other)
    work = sum(c * e.response_work(other.coupling_kernel) for c, e in est._terms())
    return est.legs.to_input(work).real


def lensing_clkk(est, geometry, sky: SkyComponents, cl_tot, lmin, lmax, Lmax, edges, fmask=None):
    """Primary lensing bias R_L² C^φφ_L (R ≈ 0 for the lensing-hardened K, computed, not assumed)."""
    fm = None if fmask is None else fourier_mask(geometry, *fmask)
    lens = LensingEstimator(geometry, sky.cl_grad, cl_tot, lmin, lmax, Lmax=Lmax, fourier_mask=fm)
    resp = _response(est, lens)
    from ..flatsky import spectrum_to_grid
    pp = np.zeros(int(Lmax) + 2)
    pp[: min(pp.size, sky.cl_pp.size)] = sky.cl_pp[: pp.size]
    f2 = resp**2 * spectrum_to_grid(pp, geometry.lmap)
    return _bin_2d(geometry, f2, np.asarray(edges, float), float(edges[-1]))


# ----------------------------------------------------------------------------- derivatives
def derivative(fn, x0: float, step: float, rtol: float = 0.01, max_halvings: int = 6):
    """Central difference of vector ``fn`` at ``x0``, step halved until it changes < rtol.

    Returns ``(derivative, step used, relative change at the last halving)``; the
    derivative is the Richardson combination (4 d_{h/2} − d_h)/3 of the converged pair
    (its O(h²) error removed). Convergence is measured as
    max_b |d_h − d_{h/2}| / max_b |d_{h/2}|. Raises if it never converges.
    """
    def cd(h):
        return (np.asarray(fn(x0 + h), float) - np.asarray(fn(x0 - h), float)) / (2 * h)

    h = float(step)
    d_prev = cd(h)
    for _ in range(max_halvings):
        h2 = h / 2
        d = cd(h2)
        scale = np.max(np.abs(d))
        change = float(np.max(np.abs(d - d_prev)) / scale) if scale > 0 else 0.0
        if not np.all(np.isfinite(d)):
            raise ValueError(f"derivative at {x0} is not finite at step {h2}")
        if change < rtol:
            return (4 * d - d_prev) / 3, h2, change
        h, d_prev = h2, d
    raise ValueError(f"numerical derivative at {x0} did not converge to {rtol:.0%} "
                     f"(last change {change:.2%} at step {h:g})")


# ----------------------------------------------------------------------------- Fisher
def fisher_matrix(derivs: dict, cov: np.ndarray, params, priors=None, extra_terms=()) -> np.ndarray:
    """F_ij = Σ ∂_i C Cov⁻¹ ∂_j C + Gaussian priors (1/σ² on the diagonal) + extra terms.

    ``extra_terms``: (derivative dict of a scalar observable, σ) pairs (τ, D_3000)."""
    params = list(params)
    D = np.array([np.asarray(derivs[p], float) for p in params])
    icov = np.linalg.inv(cov)
    F = D @ icov @ D.T
    for obs, sigma in extra_terms:
        g = np.array([float(obs.get(p, 0.0)) for p in params])
        F += np.outer(g, g) / sigma**2
    for i, p in enumerate(params):
        s = (priors or {}).get(p)
        if s is not None:
            F[i, i] += 1.0 / s**2
    return F


def marginalise(F: np.ndarray, params, keep) -> tuple:
    """(cov, σ) of the ``keep`` parameters, every other one marginalised; σ = inf where F is
    singular in that direction."""
    params = list(params)
    w, v = np.linalg.eigh(F)
    if np.min(w) <= 1e-12 * max(np.max(np.abs(w)), 1e-300):
        cov = np.linalg.pinv(F)
        degenerate = True
    else:
        cov = np.linalg.inv(F)
        degenerate = False
    idx = [params.index(k) for k in keep]
    sub = cov[np.ix_(idx, idx)]
    sig = np.sqrt(np.maximum(np.diag(sub), 0))
    if degenerate:
        sig = np.where(np.abs(v[idx, np.argmin(w)]) > 1e-6, np.inf, sig)
    return sub, sig


@dataclass
class Forecast:
    """A forecast: the keys of ``docs/forecast.md``, "Outputs" (``params``, ``fiducial``,
    ``fisher``, ``cov``, ``sigma``, ``snr``) plus the spectra it came from."""

    experiment: Experiment
    params: list
    fiducial: dict
    fisher: np.ndarray
    cov: np.ndarray
    sigma: dict
    snr: float
    L_edges: np.ndarray
    clkk: dict
    n0: np.ndarray
    covariance: np.ndarray
    derivatives: dict
    steps: dict
    summary: dict
    details: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        e = self.experiment
        return {
            "params": list(self.params),
            "fiducial": {k: float(v) for k, v in self.fiducial.items()},
            "fisher": np.asarray(self.fisher).tolist(),
            "cov": np.asarray(self.cov).tolist(),
            "sigma": {k: (None if not np.isfinite(v) else float(v)) for k, v in self.sigma.items()},
            "snr": float(self.snr),
            "summary": _clean(self.summary),
            "experiment": {"name": e.name, "channels": [c.name for c in e.instrument.channels],
                           "f_sky": e.f_sky, "n_splits": e.n_splits, "lmin": e.lmin,
                           "lmax": e.lmax, "ilc": e.ilc, "estimator": e.estimator,
                           "hardening": e.hardening, "fourier_mask": e.fourier_mask,
                           "config": _clean(e.config)},
            "L_edges": np.asarray(self.L_edges).tolist(),
            "clkk": {k: np.asarray(v).tolist() for k, v in self.clkk.items()},
            "n0": np.asarray(self.n0).tolist(),
            "covariance": np.asarray(self.covariance).tolist(),
            "derivatives": {k: np.asarray(v).tolist() for k, v in self.derivatives.items()},
            "derivative_steps": _clean(self.steps),
            "details": _clean(self.details),
            "convention": "unit",
            "dz_convention": "05-95",
        }


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _template_model(cl_tot, exp: Experiment):
    from ..theory import KSZTemplateModel

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cltot.npy"
        np.save(path, cl_tot)
        return KSZTemplateModel({"filter": {"lmin": exp.lmin, "lmax": exp.lmax, "cltot": str(path)},
                                 "L_edges": [float(x) for x in exp.L_edges]})


def run_forecast(exp: Experiment, nongaussian_cov=None, rtol: float = 0.01) -> Forecast:
    """The Fisher forecast of one experiment (``docs/forecast.md``)."""
    from ..theory.reionization import optical_depth

    t0 = time.perf_counter()
    edges = np.asarray(exp.L_edges, float)
    Lmax = float(edges[-1])
    fid = {"A_kSZ": 1.0, "z_mid": exp.fiducial["z_mid"], "dz": exp.fiducial["dz"],
           "A_late": 1.0, "A_ps": 1.0, "A_lens": 1.0}
    # kSZ power in the sky: the forecast fiducial's patchy kSZ + late-time kSZ
    model0 = _template_model_default(exp)
    lsky = max(exp.lmax, DETECT_LMAX)
    ell = np.arange(lsky + 1, dtype=float)
    cl_ksz = np.zeros(ell.size)
    cl_ksz[1:] = model0.pksz_model(fid["z_mid"], fid["dz"]).cl(ell[1:])
    if model0.late is not None:
        cl_ksz[1:] += model0.late.cl(ell[1:])
    sky = sky_components(lsky, cl_ksz)
    tp = total_power(exp, sky)
    model = _template_model(tp.cl_tot, exp)
    geom = forecast_geometry(exp.lmax, Lmax, exp.grid_side_deg)
    est = build_estimator(geom, model.cl_pksz_fiducial, tp.cl_tot, exp.lmin, exp.lmax, Lmax,
                          exp.hardening, exp.fourier_mask, sky.cl_grad)
    det = exp.instrument.channel(tp.detect_channel)
    c_ps, ps_parts = poisson_trispectrum_clkk(est, geom, tp.weights, exp.instrument.channels, sky,
                                              tp.flux_cut_jy, det.freq_ghz, tp.cl_tot, exp.lmin,
                                              exp.lmax, Lmax, edges, exp.fourier_mask)
    c_lens = lensing_clkk(est, geom, sky, tp.cl_tot, exp.lmin, exp.lmax, Lmax, edges,
                          exp.fourier_mask)

    def reion(z_mid, dz):
        return model.clkk_reion(z_mid, dz)

    c_reion = reion(fid["z_mid"], fid["dz"])
    c_late = model.clkk_late()
    on = exp.contaminants
    c_late, c_ps, c_lens = (c if on[k] else 0 * c for k, c in
                            (("late", c_late), ("poisson", c_ps), ("lensing", c_lens)))
    comps = {"reion": c_reion, "late": c_late, "poisson": c_ps, "lensing": c_lens}
    c_total = c_reion + c_late + c_ps + c_lens
    m = exp.n_splits
    var, n0_eff, P = kk_noise(est, tp.common, tp.noise_split, m, edges, c_total, exp.estimator)
    nmodes = mode_counts(edges, exp.f_sky)
    cov = gaussian_covariance(var, nmodes, nongaussian_cov)
    # derivatives
    d_z, h_z, ch_z = derivative(lambda z: reion(z, fid["dz"]), fid["z_mid"], 0.4, rtol)
    d_dz, h_dz, ch_dz = derivative(lambda d: reion(fid["z_mid"], d), fid["dz"], 0.2 * fid["dz"],
                                   rtol)
    derivs = {"A_kSZ": c_reion, "z_mid": d_z, "dz": d_dz, "A_late": c_late, "A_ps": c_ps,
              "A_lens": c_lens}
    steps = {"z_mid": {"step": h_z, "change": ch_z}, "dz": {"step": h_dz, "change": ch_dz}}
    # τ and D_3000
    def tau_fn(z_mid, dz):
        return optical_depth(model.history(z_mid, dz), cosmo=model.cosmo)

    def d3000_fn(z_mid, dz):
        return model.pksz_model(z_mid, dz).d3000() + exp.d3000_late

    extra_obs = {}
    tau0, d30 = tau_fn(fid["z_mid"], fid["dz"]), d3000_fn(fid["z_mid"], fid["dz"])
    for name, fn in (("tau", tau_fn), ("d3000", d3000_fn)):
        gz, _, _ = derivative(lambda z, fn=fn: np.atleast_1d(fn(z, fid["dz"])), fid["z_mid"], 0.4, rtol)
        gd, _, _ = derivative(lambda d, fn=fn: np.atleast_1d(fn(fid["z_mid"], d)), fid["dz"],
                              0.2 * fid["dz"], rtol)
        extra_obs[name] = {"z_mid": float(gz[0]), "dz": float(gd[0])}
    extra_terms = []
    if exp.tau_sigma is not None:
        extra_terms.append((extra_obs["tau"], exp.tau_sigma))
    if exp.d3000_sigma is not None:
        extra_terms.append((extra_obs["d3000"], exp.d3000_sigma))
    # nuisance amplitudes with priors are marginalised; without priors and not free: fixed
    nuis = [p for p in ("A_late", "A_ps", "A_lens")
            if p not in exp.params and exp.priors.get(p) is not None and np.any(derivs[p] != 0)]
    allp = list(exp.params) + nuis
    F_all = fisher_matrix(derivs, cov, allp, exp.priors, extra_terms)
    sub_cov, sig = marginalise(F_all, allp, list(exp.params))
    F = _schur(F_all, allp, list(exp.params))
    sigma = dict(zip(exp.params, sig, strict=True))
    # summary scenarios (the forecast table)
    summ = {}

    def scen(keep, extra):
        pp = list(keep) + [p for p in ("A_late", "A_ps", "A_lens")
                           if exp.priors.get(p) is not None and np.any(derivs[p] != 0)]
        Fs = fisher_matrix(derivs, cov, pp, exp.priors, extra)
        return dict(zip(keep, marginalise(Fs, pp, list(keep))[1], strict=True))

    sA = scen(["A_kSZ"], [])["A_kSZ"]
    summ["sigma_A_kSZ"] = sA
    summ["sigma_A_kSZ_no_foreground_marginalisation"] = float(
        1 / np.sqrt(c_reion @ np.linalg.solve(cov, c_reion)))
    phys = scen(["z_mid", "dz"], [])
    summ["sigma_z_mid_kk_only"], summ["sigma_dz_kk_only"] = phys["z_mid"], phys["dz"]
    tau_sig = exp.tau_sigma if exp.tau_sigma is not None else 0.007
    phys_t = scen(["z_mid", "dz"], [(extra_obs["tau"], tau_sig)])
    summ["sigma_z_mid_kk_tau"], summ["sigma_dz_kk_tau"] = phys_t["z_mid"], phys_t["dz"]
    summ["tau_sigma_used"] = tau_sig
    if exp.d3000_sigma is not None:
        phys_d = scen(["z_mid", "dz"], [(extra_obs["tau"], tau_sig),
                                         (extra_obs["d3000"], exp.d3000_sigma)])
        summ["sigma_z_mid_kk_tau_d3000"] = phys_d["z_mid"]
        summ["sigma_dz_kk_tau_d3000"] = phys_d["dz"]
        # the same without C^KK: τ and D_3000 alone (what the 4-point function adds)
        g = np.array([[extra_obs[k]["z_mid"], extra_obs[k]["dz"]] for k in ("tau", "d3000")])
        F2 = g.T @ np.diag([1 / tau_sig**2, 1 / exp.d3000_sigma**2]) @ g
        s2 = marginalise(F2, ["z_mid", "dz"], ["z_mid", "dz"])[1]
        summ["sigma_z_mid_tau_d3000_only"], summ["sigma_dz_tau_d3000_only"] = s2
        summ["d3000_sigma_used"] = exp.d3000_sigma
    summ["sigma_dz_tau_only"] = float(abs(tau_sig / extra_obs["tau"]["dz"]))
    snr = float(1.0 / sA) if np.isfinite(sA) and sA > 0 else 0.0
    details = {
        "flux_cut_mjy": tp.flux_cut_jy * 1e3, "detect_channel": tp.detect_channel,
        "sigma_s_mjy": tp.sigma_s_jy * 1e3, "nuisance_marginalised": nuis,
        "priors": exp.priors, "tau_fiducial": tau0, "d3000_fiducial": d30,
        "observable_derivatives": extra_obs, "n_modes": nmodes,
        "pairing_terms": P, "poisson_parts": ps_parts,
        "cl_tot_3000": float(tp.cl_tot[min(3000, tp.cl_tot.size - 1)]),
        "grid": {"shape": list(geom.shape), "res_arcmin": geom.res_arcmin},
        "seconds": time.perf_counter() - t0,
    }
    return Forecast(exp, list(exp.params), {p: fid[p] for p in exp.params}, F, sub_cov, sigma, snr,
                    edges, {**comps, "total": c_total}, n0_eff, cov, derivs, steps, summ, details)


def _schur(F, allp, keep):
    """Fisher matrix of ``keep`` with the other parameters marginalised (Schur complement)."""
    ik = [allp.index(k) for k in keep]
    io = [i for i in range(len(allp)) if i not in ik]
    if not io:
        return F
    A, B, C = F[np.ix_(ik, ik)], F[np.ix_(ik, io)], F[np.ix_(io, io)]
    return A - B @ np.linalg.solve(C, B.T)


def _template_model_default(exp):
    """A template model used only for its kSZ C_ℓ models (patchy, late-time) before the
    experiment's C^tot exists; its filter is irrelevant there."""
    from ..theory import KSZTemplateModel

    return KSZTemplateModel({"filter": {"lmin": exp.lmin, "lmax": exp.lmax, "cltot": "act_dr6_like"},
                             "L_edges": [float(x) for x in exp.L_edges]})


def forecast_table(forecasts) -> str:
    """Markdown table of σ(A_kSZ), σ(z_mid), σ(Δz) for a list of forecasts."""
    forecasts = list(forecasts)
    with_d = any("sigma_dz_kk_tau_d3000" in fc.summary for fc in forecasts)
    rows = ["| experiment | l_max | f_sky | splits | flux cut [mJy] | S/N(A_kSZ) | σ(A_kSZ) "
            "| σ(z_mid) C^KK | σ(Δz) C^KK | σ(z_mid) C^KK+τ | σ(Δz) C^KK+τ |"
            + (" σ(Δz) τ+D_3000 | σ(Δz) C^KK+τ+D_3000 |" if with_d else ""),
            "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if with_d else "")]

    def f(x, fmt="{:.3g}"):
        if x is None:
            return "—"
        return "∞" if not np.isfinite(x) else fmt.format(x)

    for fc in forecasts:
        e, s = fc.experiment, fc.summary
        rows.append(f"| {e.name} | {e.lmax} | {e.f_sky:g} | {e.n_splits} "
                    f"| {fc.details['flux_cut_mjy']:.2f} | {f(fc.snr, '{:.1f}')} "
                    f"| {f(s['sigma_A_kSZ'])} | {f(s['sigma_z_mid_kk_only'])} | {f(s['sigma_dz_kk_only'])} "
                    f"| {f(s['sigma_z_mid_kk_tau'])} | {f(s['sigma_dz_kk_tau'])} |"
                    + (f" {f(s.get('sigma_dz_tau_d3000_only'))} | {f(s.get('sigma_dz_kk_tau_d3000'))} |"
                       if with_d else ""))
    return "\n".join(rows) + "\n"

