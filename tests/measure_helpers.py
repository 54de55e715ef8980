"""Synthetic ILC directories for the measurement tests (Gaussian skies in splits)."""

from __future__ import annotations

import numpy as np

from ksztri_infer.flatsky import FlatSkyGeometry, gaussian_harm, patch_mask, write_map
from ksztri_infer.seeding import stream
from ksztri_infer.sky.cmb import lens_map


def merged_config(base: dict, **over) -> dict:
    """A deep copy of ``base`` with ``over`` applied (dict values update one level down)."""
    import copy

    c = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict):
            c.setdefault(k, {}).update(v)
        else:
            c[k] = v
    return c


def signal_cl(lmax=9000):
    """CMB-damping-tail-like signal + a flat D_l = 40 μK² foreground, μK²."""
    ell = np.arange(lmax + 1, dtype=float)
    d = 3000.0 * np.exp(-((ell / 1400.0) ** 1.3)) + 40.0
    cl = 2 * np.pi * d / np.maximum(ell * (ell + 1), 1)
    cl[0] = 0
    return cl


def noise_cl(uk_arcmin, lmax=9000):
    return np.full(lmax + 1, (uk_arcmin * np.pi / 10800) ** 2)


def make_ilc_dir(
    root,
    seed,
    shape=(200, 200),
    res=2.0,
    m=4,
    noise_uk=20.0,
    variants=("mv",),
    cl_sig=None,
    tau=None,
    lensing=None,
    noise_scale=None,
    lensing_on=True,
    hits=None,
):
    """Write ROOT/<variant>/ilc_split<k>.fits, ilc_spectra.npz, mask.fits; returns the geometry.

    ``tau=(cl_pksz, cl_tautau)`` adds g·sqrt(1+τ) to the signal; ``lensing=(cl_unl, cl_pp)``
    makes the signal a lensed CMB (remapped, :func:`ksztri_infer.sky.cmb.lens_map`);
    ``lensing_on=False`` keeps the same unlensed CMB unlensed (for lensed − unlensed
    differences); ``noise_scale`` per split; ``hits`` a map (or callable of the geometry)
    by whose 1/sqrt the noise of every split is modulated (inhomogeneous depth).
    """
    g = FlatSkyGeometry(shape, res)
    cl_sig = signal_cl() if cl_sig is None else cl_sig
    mask = patch_mask(g, 40.0, 10.0)
    if lensing is not None:
        cl_unl, cl_pp = lensing
        t = gaussian_harm(g, cl_unl, stream(seed, "cmb"))
        p = gaussian_harm(g, cl_pp, stream(seed, "phi"))
        sig = lens_map(g, t, p, upsample=2) if lensing_on else g.harm2map(t)
    else:
        sig = g.harm2map(gaussian_harm(g, cl_sig, stream(seed, "signal")))
    if tau is not None:
        cl_pksz, cl_tt = tau
        gk = g.harm2map(gaussian_harm(g, cl_pksz, stream(seed, "pksz")))
        tt = g.harm2map(gaussian_harm(g, cl_tt, stream(seed, "tau")))
        sig = sig + gk * np.sqrt(np.clip(1 + tt, 0, None))
    nl = noise_cl(noise_uk)
    for v in variants:
        (root / v).mkdir(parents=True, exist_ok=True)
        for k in range(m):
            s = 1.0 if noise_scale is None else noise_scale[k]
            n = g.harm2map(gaussian_harm(g, nl * s**2, stream(seed, "noise", v, k)))
            if hits is not None:
                n /= np.sqrt(hits(g) if callable(hits) else hits)
            write_map(root / v / f"ilc_split{k}.fits", (sig + n) * mask, g)
    ell_tot = cl_sig + (tau[0] if tau is not None else 0) + nl / m
    np.savez(root / "ilc_spectra.npz", **{f"cl_tot_{v}": ell_tot for v in variants})
    write_map(root / "mask.fits", mask, g)
    return g
