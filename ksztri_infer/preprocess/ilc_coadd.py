"""The ILC's first pass through the splits: the within-split spectra and the coadds
(``docs/preprocess.md``, "Harmonic ILC" and "Survey inputs").

Per split k and channel i the masked (beam-convolved) harmonic map h_i^k =
map2harm(op(mask · T_i^k)) is formed once; the equal-weight coadd Σ_k h_i^k / m and the
average within-split spectra come from it, as always (they give the cross-split signal
spectrum and the per-split noise, ``cov_cross = (m C_coadd − C_split)/(m − 1)``, which
needs equal weights). A channel with per-split inverse-variance maps (``survey.ivar``)
also gets its inverse-variance weighted coadd c_i = Σ_k ivar_k T_i^k / Σ_k ivar_k
(:func:`~.survey.ivar_coadd`, accumulated split by split), masked and transformed once:
its spectra are the ``cov_coadd`` the weights minimise (``weights_from: coadd``). The
ILC maps' own ivar maps (:func:`ilc_ivar_maps`) follow from the weights.
"""

from __future__ import annotations

import numpy as np

from .ilc import measure_cross_spectra

__all__ = ["coadd_pass", "ilc_ivar_maps"]


def coadd_pass(split_set, channels, mask, geometry, map_filter, spec, bar):
    """``(coadd, cov_split, coadd_ivar)``: the equal-weight coadd harmonic maps (one per
    channel), the split-averaged within-split spectra (:func:`~.ilc.measure_cross_spectra`
    with ``spec``) and the harmonic maps of the coadds with inverse-variance weights where
    a channel has ivar maps (the equal-weight coadd elsewhere), None when none has;
    ``bar`` is updated per split."""
    op = (lambda x: x) if map_filter is None else map_filter
    m = split_set.n_splits
    has = getattr(split_set, "has_ivar", None)
    weighted = [has is not None and has(c.name) for c in channels]
    num = [np.zeros(geometry.shape) if w else None for w in weighted]
    den = [np.zeros(geometry.shape) if w else None for w in weighted]
    coadd = [np.zeros(geometry.hshape, complex) for _ in channels]
    cov_split = 0.0
    for k in range(m):
        harms = []
        for i, ch in enumerate(channels):
            x = split_set.read(ch.name, k)
            harms.append(geometry.map2harm(op(x * mask)))
            if weighted[i]:
                iv = split_set.ivar(ch.name, k)
                num[i] += iv * x
                den[i] += iv
            del x
        for c, h in zip(coadd, harms):
            c += h / m
        cov_split = cov_split + measure_cross_spectra(geometry, harms, **spec) / m
        del harms
        bar.update(1)
    if not any(weighted):
        return coadd, cov_split, None
    out = []
    for i in range(len(channels)):
        if not weighted[i]:
            out.append(coadd[i])
            continue
        c = np.where(den[i] > 0, num[i] / np.where(den[i] > 0, den[i], 1.0), 0.0)
        out.append(geometry.map2harm(op(c * mask)))
    return coadd, cov_split, out


def ilc_ivar_maps(result, split_set, k: int) -> dict:
    """``{variant: ivar of split k's ILC map}`` (1/μK² per pixel, the noise before the mask)
    from the channels' ivar maps (``survey.ivar``), for the measurement's noise model
    (``noise_model: inhomogeneous``): for white noise of pixel variance 1/ivar_i(x) in channel i the
    ILC map Σ_i F_i ⋆ n_i (F_i = w_i/B_i, :meth:`~.ilc_maps.ILCResult.channel_filters`) has
    local variance Σ_i Ω(x) g_i / ivar_i(x), g_i = ∫ F_i² (the backend's ``integrate``:
    Σ_ℓ (2ℓ+1)/(4π) F_i² on the sphere), Ω(x) the pixel area. Slowly varying depth assumed;
    channels without ivar maps add nothing; 0 where a channel with weight has ivar = 0."""
    g = result.geometry
    areas = g.pixel_areas() if callable(getattr(g, "pixel_areas", None)) else g.pixel_area
    areas = np.asarray(areas, dtype=float)
    ivs = {c.name: split_set.ivar(c.name, k) for c in result.channels if split_set.has_ivar(c.name)}
    out = {}
    for v in result.cfg.variants:
        var, dead = np.zeros(g.shape), np.zeros(g.shape, bool)
        for c, f in zip(result.channels, result.channel_filters(v)):
            gi = g.integrate(f**2)
            if c.name not in ivs or gi <= 0:
                continue
            iv = ivs[c.name]
            var += gi * areas * np.where(iv > 0, 1.0 / np.where(iv > 0, iv, 1.0), 0.0)
            dead |= iv <= 0
        out[v] = np.where(dead | (var <= 0), 0.0, 1.0 / np.where(var > 0, var, 1.0))
    return out
