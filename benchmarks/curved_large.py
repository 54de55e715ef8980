"""A whole ``ksztri measure`` on a large CAR footprint: wall time and peak memory, against
the timing model (``docs/sphere.md``, "Curved measurement cost").

A Gaussian sky of 4 splits (a CMB-damping-tail-like signal plus a flat D_ℓ = 40 μK²
foreground, white noise of ``--noise`` μK·arcmin per split) is drawn as full-sky alms to the
maps' band-limit, synthesised on the footprint's CAR pixels and written as a ``ksztri ilc``
folder (``KSZBACK = 'car'``; mask: a cosine taper of ``--taper`` degrees of the great-circle
distance to the footprint's border, 0.3° in). Then the measurement runs on it with the
paper's filter (ℓ 3000–4000, its 8 L bins) and ``--sims`` RDN0 / covariance / transfer
simulations on ``--processes`` worker processes (one SHT thread each), and the result is
compared with :func:`.curved_cost.survey_seconds` for the same counts and ranks.

    python -m ksztri_infer.benchmarks.curved_large --out DIR   # 20° × 102°: 2040 deg²

Prints one JSON record (also ``DIR/curved_large.json``): footprint, area, sizes, seconds
(sky, measurement, model), peak resident memory of the main process and of the largest
worker (``getrusage``), and the measured C^KK / σ with its χ² (the measurement's own
covariance, Hartlap-corrected) and PTE (a Gaussian sky: consistent with zero). A rerun on
the same ``--out`` reuses the measurement's cache (its seconds are then not the cost).
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np

__all__ = ["write_gaussian_ilc", "run_large_measurement"]


def _signal_cl(lmax: int) -> np.ndarray:
    ell = np.arange(lmax + 1, dtype=float)
    cl = 2 * np.pi * (3000.0 * np.exp(-((ell / 1400.0) ** 1.3)) + 40.0) / np.maximum(ell * (ell + 1), 1)
    cl[0] = 0.0
    return cl


def write_gaussian_ilc(root: Path, geometry, seed: int, noise_uk_arcmin: float, taper_deg: float,
                       splits: int = 4) -> None:
    """The Gaussian ILC folder of the module doc on ``geometry`` (a CarGeometry)."""
    from ksztri_infer.flatsky import write_map
    from ksztri_infer.seeding import stream
    from ksztri_infer.sphere.survey import cosine_apodize

    lmax = geometry.lmax
    white = np.full(lmax + 1, (noise_uk_arcmin * np.pi / 10800.0) ** 2)
    dec, ra = (np.radians(v) for v in np.meshgrid(*geometry.dec_ra(), indexing="ij"))
    pad = np.radians(0.3)
    inner = ((dec > dec.min() + pad) & (dec < dec.max() - pad)
             & (ra > ra.min() + pad / np.cos(dec)) & (ra < ra.max() - pad / np.cos(dec)))
    mask = cosine_apodize(inner, geometry, taper_deg)

    def write(path, data):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_map(path, np.asarray(data), geometry, header_cards={"KSZBACK": "car"}, wcs=geometry.wcs)

    def field(cl, *key):
        return np.asarray(geometry.harm2map(geometry.gaussian_harm(cl, stream(seed, *key))))

    sig = field(_signal_cl(lmax), "signal")
    for k in range(splits):
        write(root / "mv" / f"ilc_split{k}.fits", (sig + field(white, "noise", k)) * mask)
    np.savez(root / "ilc_spectra.npz", cl_tot_mv=_signal_cl(lmax) + white / splits)
    write(root / "mask.fits", mask)


def run_large_measurement(out: Path, dec=(-10.0, 10.0), ra=(0.0, 102.0), res: float = 2.0,
                          sims=(16, 48, 4), processes: int = 2, noise: float = 25.0,
                          taper: float = 1.0, seed: int = 0) -> dict:
    """Write the sky, run the measurement, return the record of the module doc."""
    from scipy.stats import chi2 as chi2_dist

    from ksztri_infer.measure.pipeline import run_measurement
    from ksztri_infer.sphere import CarGeometry

    from .curved_cost import survey_seconds

    out = Path(out)
    g = CarGeometry.from_footprint(res, dec_range_deg=list(dec), ra_range_deg=list(ra))
    t0 = time.time()
    write_gaussian_ilc(out / "ilc", g, seed, noise, taper)
    t_sky = time.time() - t0
    n_rdn0, n_cov, n_transfer = (int(v) for v in sims)
    cfg = {"lmin": 3000, "lmax": 4000, "fourier_mask": {"enabled": False},
           "sims": {"n_rdn0": n_rdn0, "n_cov": n_cov, "n_transfer": n_transfer, "n_n1": 0, "seed": seed},
           "executor": {"kind": "processes", "processes": int(processes)}}
    t1 = time.time()
    m = run_measurement(out / "ilc", out / "ilc" / "mask.fits", out / "measure", cfg)["measurement"]
    t_measure = time.time() - t1
    model = survey_seconds(dec[1] - dec[0], ranks=processes, n_rdn0=n_rdn0, n_cov=n_cov,
                           n_transfer=n_transfer)
    gb = 1024.0**2  # ru_maxrss is in kB on Linux
    c, cov = np.array(m["clkk"]), np.array(m["cov"])
    z = c / np.array(m["clkk_err"])
    hartlap = (n_cov - c.size - 2) / (n_cov - 1.0)
    chi2 = float(c @ np.linalg.solve(cov, c)) * hartlap
    return {
        "footprint_deg": {"dec": list(dec), "ra": list(ra)}, "res_arcmin": res,
        "area_deg2": round(float(np.sum(np.asarray(g.pixel_areas()))) * (180 / np.pi) ** 2, 1),
        "map_shape": list(g.shape), "analysis_grid": m["analysis_grid"],
        "sims": {"n_rdn0": n_rdn0, "n_cov": n_cov, "n_transfer": n_transfer}, "processes": processes,
        "sky_seconds": round(t_sky, 1), "measure_seconds": round(t_measure, 1),
        "model_seconds": round(model["total"], 1),
        "peak_rss_gb": {"main": round(_maxrss(resource.RUSAGE_SELF) / gb, 2),
                        "largest_worker": round(_maxrss(resource.RUSAGE_CHILDREN) / gb, 2)},
        "clkk_over_sigma": [round(float(v), 2) for v in z],
        "chi2": round(chi2, 2), "hartlap": round(hartlap, 3),
        "pte": round(float(chi2_dist.sf(chi2, c.size)), 3),
    }


def _maxrss(who) -> float:
    return float(resource.getrusage(who).ru_maxrss)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--dec", nargs=2, type=float, default=(-10.0, 10.0))
    p.add_argument("--ra", nargs=2, type=float, default=(0.0, 102.0))
    p.add_argument("--res", type=float, default=2.0, help="pixel size, arcmin")
    p.add_argument("--sims", nargs=3, type=int, default=(16, 48, 4), help="RDN0, covariance, transfer")
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--noise", type=float, default=25.0, help="μK·arcmin per split")
    from ksztri_infer.outputs import write_json

    a = p.parse_args(argv)
    rec = run_large_measurement(a.out, a.dec, a.ra, a.res, a.sims, a.processes, a.noise)
    write_json(a.out / "curved_large.json", rec)
    print((a.out / "curved_large.json").read_text())


if __name__ == "__main__":
    main()
