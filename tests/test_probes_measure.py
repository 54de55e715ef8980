"""Bad-input probes of ``ksztri measure`` (tests/probes.py): one line, exit 2, nothing written.

A tiny ILC folder (4 splits of a 64² patch, mask, ilc_spectra.npz, ilc.json) and a tiny
noise library are built once; each probe copies them, damages one thing — a file missing,
truncated, bit-flipped, of the wrong shape or geometry, holding NaN or only zeros, a
mask outside [0, 1], a C^tot ≤ 0 in the filter range, a bad config value — and runs
``ksztri measure`` in-process. Every probe fails before any work (nothing under its
folder changes), except a noise file whose data are bad: that is found when the loop
reads it, after the simulations before it were cached (``OUT/cache`` may stay, no
results are written; ``docs/measurement.md``, "Bad input").
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from measure_helpers import make_ilc_dir, noise_cl
from probes import Probe, assert_one_line_exit_2

from ksztri_infer.flatsky import FlatSkyGeometry, gaussian_harm, read_map, write_map
from ksztri_infer.seeding import stream

SHAPE, RES = (64, 64), 2.0
#: a config on which the loops are short (1 bin, 2 + 4 simulations, no transfer, no N1)
TINY = {
    "lmin": 2000, "lmax": 3500, "L_edges": [150.0, 450.0],
    "fourier_mask": {"enabled": False}, "filter": {"pksz": "flat"},
    "transfer": {"enabled": False},
    "sims": {"n_rdn0": 2, "n_cov": 4, "n_transfer": 0, "n_n1": 0, "n_calibration": 0},
}
N_NOISE = 2 + 1 + 4  # noise files 0 … n_rdn0 + n_cov


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """(ILC folder, noise library folder), built once."""
    root = tmp_path_factory.mktemp("probe_ilc")
    ilc = root / "ilc"
    g = make_ilc_dir(ilc, seed=5, shape=SHAPE, res=RES)
    mask = read_map(ilc / "mask.fits")[1]
    (ilc / "ilc.json").write_text(json.dumps({"w2": float(np.mean(mask**2))}))
    nl = noise_cl(20.0)
    for sim in range(N_NOISE):
        for k in range(4):
            p = root / "noise" / "mv" / f"sim{sim:03d}_split{k}.fits"
            p.parent.mkdir(parents=True, exist_ok=True)
            write_map(p, g.harm2map(gaussian_harm(g, nl, stream(3, "noise", sim, k))), g)
    return ilc, root / "noise"


# ------------------------------------------------------------------ damage
def truncate(p: Path) -> None:
    b = p.read_bytes()
    p.write_bytes(b[: len(b) // 2])


def flip(p: Path, offset: int) -> None:
    """Flip the lowest bit of byte ``offset`` (negative: from the end)."""
    b = bytearray(p.read_bytes())
    b[offset] ^= 0x01
    p.write_bytes(bytes(b))


def set_pixels(p: Path, fn) -> None:
    """Rewrite the FITS map ``p`` with ``fn(data)`` (same header; NaN allowed)."""
    from astropy.io import fits

    g, data = read_map(p)
    fits.PrimaryHDU(fn(data.copy()), header=g.make_wcs().to_header()).writeto(p, overwrite=True)


def nan_at(data):
    data[3, 4] = np.nan
    return data


def inf_at(data):
    data[5, 6] = np.inf
    return data


def set_spectra(ilc: Path, **arrays) -> None:
    """Rewrite ilc_spectra.npz with ``arrays`` replacing (None: removing) its entries."""
    with np.load(ilc / "ilc_spectra.npz") as z:
        cur = dict(z)
    for k, v in arrays.items():
        if v is None:
            cur.pop(k)
        else:
            cur[k] = v
    np.savez(ilc / "ilc_spectra.npz", **cur)


def cl_tot(ilc: Path) -> np.ndarray:
    with np.load(ilc / "ilc_spectra.npz") as z:
        return z["cl_tot_mv"].copy()


def with_zero_range(ilc: Path, value: float) -> None:
    c = cl_tot(ilc)
    c[2500:2600] = value
    set_spectra(ilc, cl_tot_mv=c)


def wrong_geometry(p: Path, shape=(48, 64), res=RES) -> None:
    """A map of another geometry, values in [0, 1] (a valid mask but for its geometry)."""
    g = FlatSkyGeometry(shape, res)
    write_map(p, np.random.default_rng(0).uniform(0.1, 0.9, shape), g)


def cube(p: Path) -> None:
    from astropy.io import fits

    fits.PrimaryHDU(np.ones((2, *SHAPE))).writeto(p, overwrite=True)


def sin_projection(p: Path) -> None:
    from astropy.io import fits

    with fits.open(p) as hdul:
        data, header = hdul[0].data.copy(), hdul[0].header.copy()
    header["CTYPE1"], header["CTYPE2"] = "RA---SIN", "DEC--SIN"
    fits.PrimaryHDU(data, header=header).writeto(p, overwrite=True)


# ------------------------------------------------------------------ the probes
S1 = "mv/ilc_split1.fits"
NOISE = "noise/mv/sim{sim:03d}_split{split}.fits"


def _case(damage, names, cfg=None, mask=None, maps=None, noise=False, at_read=False, argv=()):
    return dict(damage=damage, names=names, cfg=cfg, mask=mask, maps=maps, noise=noise, at_read=at_read,
                argv=argv)


def _noise_cfg(**sims):
    return {**TINY, "sims": {**TINY["sims"], **sims}}


CASES = {
    # ILC split maps
    "split-missing": _case(lambda d: (d / S1).unlink(), ["missing split", "mv"]),
    "variant-missing": _case(None, ["tsz_nulled"], cfg={**TINY, "legs": ["mv", "tsz_nulled", "mv", "mv"]}),
    "too-few-splits": _case(lambda d: (d / "mv/ilc_split3.fits").unlink(), ["3 splits", "4 needed"]),
    "maps-dir-missing": _case(None, ["nowhere", "does not exist"], maps="nowhere"),
    "split-truncated": _case(lambda d: truncate(d / S1), [S1, "truncated"]),
    "split-empty": _case(lambda d: (d / S1).write_bytes(b""), [S1]),
    "split-not-fits": _case(lambda d: (d / S1).write_text("not a FITS file\n"), [S1]),
    "split-bitflip-simple": _case(lambda d: flip(d / S1, 0), [S1, "SIMPLE"]),
    "split-bitflip-naxis": _case(lambda d: flip(d / S1, 3 * 80 + 29), [S1, "geometry"]),
    "split-bitflip-bitpix": _case(lambda d: flip(d / S1, 80 + 29), [S1]),
    "split-3d": _case(lambda d: cube(d / S1), [S1, "2D"]),
    "split-wrong-geometry": _case(lambda d: wrong_geometry(d / S1), [S1, "geometry", "mask.fits"]),
    "split-wrong-resolution": _case(lambda d: wrong_geometry(d / S1, SHAPE, 1.5), [S1, "geometry"]),
    "split-projection": _case(lambda d: sin_projection(d / S1), [S1, "projection"]),
    "split-nan": _case(lambda d: set_pixels(d / S1, nan_at), [S1, "NaN"]),
    "split-inf": _case(lambda d: set_pixels(d / S1, inf_at), [S1, "inf"]),
    "split-all-zero": _case(lambda d: set_pixels(d / S1, np.zeros_like), [S1, "no power"]),
    "split-constant": _case(lambda d: set_pixels(d / S1, lambda x: np.full_like(x, 3.0)), [S1, "no power"]),
    "split-huge": _case(lambda d: set_pixels(d / S1, lambda x: x * 1e300), [S1, "not finite"]),
    # the mask
    "mask-missing": _case(None, ["nomask.fits", "does not exist"], mask="nomask.fits"),
    "mask-truncated": _case(lambda d: truncate(d / "mask.fits"), ["mask.fits", "truncated"]),
    "mask-bitflip": _case(lambda d: flip(d / "mask.fits", 0), ["mask.fits"]),
    "mask-nan": _case(lambda d: set_pixels(d / "mask.fits", nan_at), ["mask.fits", "NaN"]),
    "mask-above-one": _case(lambda d: set_pixels(d / "mask.fits", lambda m: m * 1.5),
                            ["mask.fits", "[0, 1]"]),
    "mask-negative": _case(lambda d: set_pixels(d / "mask.fits", lambda m: m - 0.1),
                           ["mask.fits", "[0, 1]"]),
    "mask-all-zero": _case(lambda d: set_pixels(d / "mask.fits", np.zeros_like), ["mask.fits", "zero"]),
    "mask-wrong-geometry": _case(lambda d: wrong_geometry(d / "mask.fits"), ["mask.fits", "geometry"]),
    "mask-3d": _case(lambda d: cube(d / "mask.fits"), ["mask.fits", "2D"]),
    # ilc_spectra.npz
    "spectra-missing": _case(lambda d: (d / "ilc_spectra.npz").unlink(), ["ilc_spectra.npz"]),
    "spectra-truncated": _case(lambda d: truncate(d / "ilc_spectra.npz"), ["ilc_spectra.npz"]),
    "spectra-bitflip": _case(lambda d: flip(d / "ilc_spectra.npz", 30000), ["ilc_spectra.npz"]),
    "spectra-not-npz": _case(lambda d: (d / "ilc_spectra.npz").write_text("x"), ["ilc_spectra.npz", "zip"]),
    "spectra-lacks-key": _case(lambda d: set_spectra(d, cl_tot_mv=None, other=np.ones(3)),
                               ["ilc_spectra.npz", "cl_tot_mv"]),
    "cltot-nan": _case(lambda d: set_spectra(d, cl_tot_mv=np.where(np.arange(9001) == 7000, np.nan,
                                                                   cl_tot(d))),
                       ["ilc_spectra.npz", "cl_tot_mv", "NaN"]),
    "cltot-zero-in-range": _case(lambda d: with_zero_range(d, 0.0), ["ilc_spectra.npz", "cl_tot_mv", "> 0"]),
    "cltot-negative-in-range": _case(lambda d: with_zero_range(d, -1e-6), ["ilc_spectra.npz", "> 0"]),
    "cltot-too-short": _case(lambda d: set_spectra(d, cl_tot_mv=cl_tot(d)[:3000]),
                             ["ilc_spectra.npz", "3500"]),
    "cltot-2d": _case(lambda d: set_spectra(d, cl_tot_mv=np.ones((2, 5000))), ["ilc_spectra.npz", "1D"]),
    "cltot-strings": _case(lambda d: set_spectra(d, cl_tot_mv=np.array(["a", "b"])), ["ilc_spectra.npz"]),
    "theory-lacks-split-spectra": _case(None, ["cl_tot_split_mv", "ilc_spectra.npz"],
                                        cfg=_noise_cfg(kind="theory")),
    # ilc.json
    "ilcjson-truncated": _case(lambda d: truncate(d / "ilc.json"), ["ilc.json", "JSON"]),
    "ilcjson-bitflip": _case(lambda d: flip(d / "ilc.json", 0), ["ilc.json", "JSON"]),
    "ilcjson-list": _case(lambda d: (d / "ilc.json").write_text("[1, 2]"), ["ilc.json", "object"]),
    "ilcjson-w2-nan": _case(lambda d: (d / "ilc.json").write_text('{"w2": NaN}'), ["ilc.json", "w2"]),
    "ilcjson-w2-string": _case(lambda d: (d / "ilc.json").write_text('{"w2": "x"}'), ["ilc.json", "w2"]),
    "ilcjson-other-mask": _case(lambda d: (d / "ilc.json").write_text('{"w2": 0.01}'), ["another mask"]),
    # noise files: checked before work (existence, header, geometry) …
    "noise-missing": _case(lambda d: (d.parent / "noise/mv/sim006_split2.fits").unlink(),
                           ["sim006_split2.fits", "does not exist"], noise=True),
    "noise-truncated": _case(lambda d: truncate(d.parent / "noise/mv/sim005_split0.fits"),
                             ["sim005_split0.fits", "truncated"], noise=True),
    "noise-bitflip": _case(lambda d: flip(d.parent / "noise/mv/sim004_split1.fits", 0),
                           ["sim004_split1.fits"], noise=True),
    "noise-wrong-shape": _case(lambda d: wrong_geometry(d.parent / "noise/mv/sim006_split3.fits"),
                               ["sim006_split3.fits", "geometry"], noise=True),
    "noise-wrong-resolution": _case(lambda d: wrong_geometry(d.parent / "noise/mv/sim001_split0.fits",
                                                             SHAPE, 1.0),
                                    ["sim001_split0.fits", "geometry"], noise=True),
    "noise-3d": _case(lambda d: cube(d.parent / "noise/mv/sim003_split0.fits"), ["sim003_split0.fits", "2D"],
                      noise=True),
    "noise-bad-template": _case(None, ["sims.noise_files"], cfg=_noise_cfg(noise_files="n/{foo}.fits")),
    # … and their data when read (completed cache entries may stay)
    "noise-nan-at-read": _case(lambda d: set_pixels(d.parent / "noise/mv/sim002_split1.fits", nan_at),
                               ["sim002_split1.fits", "NaN"], noise=True, at_read=True),
    "noise-zero-at-read": _case(lambda d: set_pixels(d.parent / "noise/mv/sim002_split0.fits", np.zeros_like),
                                ["sim002_split0.fits", "zero"], noise=True, at_read=True),
    # the config
    "config-missing": _case(None, ["noconfig.yaml"], argv=("--config", "noconfig.yaml")),
    "config-not-yaml": _case(None, ["bad.yaml", "YAML"], argv=("--config", "bad.yaml")),
    "config-unknown-key": _case(None, ["nonsense"], cfg={**TINY, "nonsense": 1}),
    "config-lmin-above-lmax": _case(None, ["lmin"], cfg={**TINY, "lmin": 4000}),
    "config-n_cov-small": _case(None, ["sims.n_cov"], cfg=_noise_cfg(n_cov=3)),
    "config-n_rdn0-negative": _case(None, ["sims.n_rdn0"], cfg=_noise_cfg(n_rdn0=-1)),
    "config-legs-three": _case(None, ["legs"], cfg={**TINY, "legs": ["mv", "mv", "mv"]}),
    "config-L_edges-decreasing": _case(None, ["L_edges"], cfg={**TINY, "L_edges": [450.0, 150.0]}),
    "config-executor": _case(None, ["executor.kind"], cfg={**TINY, "executor": {"kind": "gpu"}}),
    "config-hardening": _case(None, ["hardening"], cfg={**TINY, "hardening": "magic"}),
    "config-band-inf": _case(None, ["band"], cfg={**TINY, "band": float("inf")}),
    "config-lmax-beyond-nyquist": _case(None, ["lmax", "nyquist"], cfg={**TINY, "lmax": 5300}),
    "config-max-tau-rms": _case(None, ["transfer.max_tau_rms"],
                                cfg={**TINY, "transfer": {"max_tau_rms": 2.0}}),
    "no-maps-option": _case(None, ["--maps"], maps=False),
}


def _probe(case: dict, base, tmp: Path, pid: str) -> Probe:
    ilc, noise = base
    inputs = tmp / "in"
    shutil.copytree(ilc, inputs / "ilc")
    if case["noise"]:
        shutil.copytree(noise, inputs / "noise")
    d = inputs / "ilc"
    cfg = case["cfg"]
    if case["noise"]:
        cfg = _noise_cfg(noise_files=str(inputs / NOISE))
    if case["damage"] is not None:
        case["damage"](d)
    out = tmp / "out"
    argv = ["measure", "--out", out, "--quiet", "--no-plots"]
    if case["maps"] is not False:
        argv += ["--maps", d if case["maps"] is None else inputs / case["maps"]]
    if case["mask"] is not None:
        argv += ["--mask", inputs / case["mask"]]
    if case["argv"]:
        argv += [case["argv"][0], inputs / case["argv"][1]]
        if case["argv"][1] == "bad.yaml":
            (inputs / "bad.yaml").write_text("lmin: [1, 2\n")
    else:
        (inputs / "measure.yaml").write_text(yaml.safe_dump(TINY if cfg is None else cfg))
        argv += ["--config", inputs / "measure.yaml"]
    if case["at_read"]:  # the inputs unchanged; OUT may keep its cache, nothing else
        return Probe(pid, tuple(argv), tuple(case["names"]), watch=(inputs, out), allowed=("cache",))
    return Probe(pid, tuple(argv), tuple(case["names"]), watch=(tmp,))


@pytest.mark.parametrize("pid", list(CASES))
def test_probe(pid, base, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("p")  # a neutral path: the error line must name the file itself
    probe = _probe(CASES[pid], base, tmp, pid)
    assert_one_line_exit_2(probe)
    out = tmp / "out"
    if not CASES[pid]["at_read"]:
        assert not out.exists()
    else:  # found when read: after the first simulation was done and cached, nothing else written
        assert sorted(p.name for p in out.glob("cache/sims-*/0*.npz")) == ["000000.npz"]
        assert sorted(p.name for p in out.iterdir()) == ["cache"]


def test_the_probes_inputs_measure(base, tmp_path):
    """The undamaged tiny inputs (with and without the noise files) pass every check: the
    probes fail for their one damage alone (``prepare`` is all checks plus the setup)."""
    from ksztri_infer.measure.preparation import prepare

    ilc, noise = base
    prepare(ilc, ilc / "mask.fits", TINY)
    st = prepare(ilc, ilc / "mask.fits", _noise_cfg(noise_files=str(noise.parent / NOISE)))
    assert st.sims.noise_library is not None


def test_at_least_forty_probes():
    assert len(CASES) >= 40
