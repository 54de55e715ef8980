"""The ILC's first pass through the splits: the within-split spectra and the coadds
(``docs/preprocess.md``, "Harmonic ILC" and "Survey inputs").

Per split k and channel i the masked (beam-convolved) harmonic map h_i^k =
map2harm(op(mask · T_i^k)) is formed once; the equal-weight coadd Σ_k h_i^k / m and the
average within-split spectra come from it, as always (they give the cross-split signal
spectrum and the per-split noise, ``cov_cross = (m C_coadd − C_split)/(m − 1)``, which
needs equal weights). A channel with per-split inverse-variance maps (``survey.ivar``)
also gets its inverse-variance weighted coadd c_i = Σ_k ivar_k T_i^k / Σ_k ivar_k
(:func:`~.survey.ivar_coadd`, accumulated split by split), masked and transformed once:
its spectra are the ``cov_coadd`` the weights minimise (``weights_from: coadd``).
"""

from __future__ import annotations

import numpy as np

from .ilc import measure_cross_spectra

__all__ = ["coadd_pass"]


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
