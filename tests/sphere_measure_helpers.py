"""Synthetic CAR ILC directories for the curved-sky measurement tests: Gaussian skies in
splits on a band of the sphere, written as ``ksztri ilc`` writes them (``KSZBACK = 'car'``).

The sky is drawn as alms on the full sky to ``lmax_sky`` and synthesised on the band's
pixels (pixell through :class:`ksztri_infer.sphere.CarGeometry`); the mask is a cosine
taper of the great-circle distance to the band's edges (dec edges; RA edges measured
along the parallel, cos δ × ΔRA, exact enough for a 10° equatorial band).
"""

from __future__ import annotations

import numpy as np
from measure_helpers import noise_cl, signal_cl

from ksztri_infer.flatsky import write_map
from ksztri_infer.seeding import stream


def car_band(res=3.0, dec=(-5.0, 5.0), ra=(0.0, 10.0), lmax=None):
    from ksztri_infer.sphere import CarGeometry

    return CarGeometry.from_footprint(res, dec_range_deg=list(dec), ra_range_deg=list(ra), lmax=lmax)


def band_mask(g, taper_deg=1.5, pad_deg=0.3):
    """1 inside, cosine taper over ``taper_deg`` starting ``pad_deg`` from the band's edges."""
    dec_rows, ra_cols = g.dec_ra()  # degrees; RA continuous along the columns
    dec, ra = np.meshgrid(dec_rows, ra_cols, indexing="ij")
    d0, d1 = dec.min(), dec.max()
    r0, r1 = ra.min(), ra.max()
    dist = np.minimum(np.minimum(dec - d0, d1 - dec),
                      np.minimum(ra - r0, r1 - ra) * np.cos(np.radians(dec)))
    x = np.clip((dist - pad_deg) / taper_deg, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _write(path, data, g):
    path.parent.mkdir(parents=True, exist_ok=True)
    write_map(path, np.asarray(data), g, header_cards={"KSZBACK": "car"}, wcs=g.wcs)


def make_car_ilc_dir(root, seed, g=None, m=4, noise_uk=20.0, cl_sig=None, tau=None, lmax_sky=3000,
                     keep: dict | None = None):
    """Write ROOT/mv/ilc_split<k>.fits, ilc_spectra.npz and mask.fits on the CAR band ``g``
    (default :func:`car_band`); returns the geometry. ``tau=(cl_pksz, cl_tautau)`` adds
    g·sqrt(1+τ) to the signal (the modulated patchy-kSZ sky); ``keep`` (a dict) receives
    the τ map, the mask and the sky's geometry (key ``tau``, ``mask``, ``sky``)."""
    from ksztri_infer.sphere import CarGeometry

    g = car_band() if g is None else g
    full = CarGeometry(g.shape, g.wcs, lmax_sky)  # the band's pixels, the sky's band-limit
    cl_sig = signal_cl(lmax_sky) if cl_sig is None else cl_sig

    def field(cl, *key):
        return np.asarray(full.harm2map(full.gaussian_harm(cl, stream(seed, *key))))

    mask = band_mask(g)
    sig = field(cl_sig, "signal")
    if tau is not None:
        cl_pksz, cl_tt = tau
        t = field(cl_tt, "tau")
        sig = sig + field(cl_pksz, "pksz") * np.sqrt(np.clip(1 + t, 0, None))
        if keep is not None:
            keep.update(tau=t, mask=mask, sky=full)
    nl = noise_cl(noise_uk, lmax_sky)
    for k in range(m):
        _write(root / "mv" / f"ilc_split{k}.fits", (sig + field(nl, "noise", "mv", k)) * mask, g)
    ell_tot = cl_sig + (tau[0] if tau is not None else 0) + nl / m
    np.savez(root / "ilc_spectra.npz", cl_tot_mv=ell_tot)
    _write(root / "mask.fits", mask, g)
    return g
