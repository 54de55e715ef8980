"""Survey inputs on CAR maps: Planck HEALPix maps reprojected, a Galactic mask rotated.

``ksztri survey planck --healpix FILE --freq GHZ --like MAP --out OUT.fits [--splits m]``
reprojects a
HEALPix frequency map (Planck, Galactic coordinates; unit K_CMB or MJy/sr from its TUNIT
card or ``--unit``) to the CAR geometry of ``MAP`` in μK_CMB (``--pixwin-datapath``:
healpy-data's folder, to divide out the HEALPix pixel window), with the cards KSZBACK =
'car' and FREQ; ``--out maps/p545_split{k}.fits --splits 4`` writes it once per split (a
``shared_splits`` channel) for ``ksztri ilc``. ``ksztri survey galmask --healpix FILE
[--field 2] --apod-deg 3 --like MAP --out mask.fits`` makes the apodized equatorial CAR
mask of a HEALPix Galactic mask (Planck's GAL060 is field 2 of HFI_Mask_GalPlane).
Method: docs/sphere.md ("Survey inputs on the sphere"). Bad input: one line, exit 2.
"""

from __future__ import annotations


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="survey_command", metavar="<kind>")
    for name, helptext in (("planck", "a HEALPix frequency map to CAR in μK_CMB"),
                           ("galmask", "a HEALPix Galactic mask to an apodized equatorial CAR mask")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--healpix", required=True, help="HEALPix FITS file (RING or NESTED)")
        p.add_argument("--like", required=True, help="a CAR map whose geometry the output takes")
        p.add_argument("--out", required=True, help="output FITS map")
        p.add_argument("--field", type=int, default=0, help="column of the HEALPix file (default 0)")
        p.add_argument("--lmax", type=int, default=None,
                       help="band-limit of the reprojection (default: the CAR grid's N − 1)")
        if name == "planck":
            p.add_argument("--freq", type=float, required=True, help="band reference frequency, GHz")
            p.add_argument("--unit", default=None, help="K_CMB, uK_CMB or MJy/sr (default: TUNIT card)")
            p.add_argument("--uk-per-unit", type=float, default=None,
                           help="μK_CMB per map unit, replacing the dB/dT conversion at --freq "
                           "(e.g. a bandpass-integrated coefficient)")
            p.add_argument("--splits", type=int, default=None,
                           help="write the map once per split: --out must hold {k} (k = 0 … splits − 1)")
            p.add_argument("--pixwin-datapath", default=None,
                           help="healpy-data folder with pixel_window_functions/ (default: not divided)")
        else:
            p.add_argument("--apod-deg", type=float, default=3.0, help="cosine taper width, degrees")
        p.add_argument("--quiet", action="store_true")


def _car_geometry(path, lmax):
    from ..preprocess.map_files import read_map_file
    from ..readers import InputError

    g, _, _ = read_map_file(path, "--like map", "car", lmax)
    if lmax is not None and lmax < 1:
        raise InputError(f"--lmax must be ≥ 1, got {lmax}")
    return g


def _split_outputs(out: str, splits) -> list:
    """The output paths: ``out``, or with ``splits`` ``out.format(k=k)`` for every split."""
    if splits is None:
        if "{k}" in out:
            raise ValueError(f"--out {out} holds {{k}}: give --splits")
        return [out]
    if splits < 1 or "{k}" not in out:
        raise ValueError(f"--splits {splits}: needs ≥ 1 and an --out holding {{k}}, got {out}")
    return [out.format(k=k) for k in range(splits)]


def run(args) -> int:
    from ..flatsky.io import write_map
    from ..maps_backend import output_cards
    from ..outputs import check_writable
    from ..preprocess.survey import galactic_mask, healpix_to_car_uk

    kind = getattr(args, "survey_command", None)
    if kind is None:
        raise ValueError("choose planck or galmask (see --help)")
    for out in _split_outputs(args.out, getattr(args, "splits", None)):
        check_writable(out, "file")
    geometry = _car_geometry(args.like, args.lmax)  # every input checked before any work
    cards, wcs = output_cards(geometry)
    if kind == "planck":
        if not args.freq > 0:
            raise ValueError(f"--freq must be > 0 GHz, got {args.freq}")
        outs = _split_outputs(args.out, args.splits)
        m = healpix_to_car_uk(args.healpix, geometry, args.freq, args.unit, args.field,
                              pixwin_datapath=args.pixwin_datapath, uk_per_unit=args.uk_per_unit)
        for out in outs:
            write_map(out, m, geometry, {**cards, "FREQ": float(args.freq)}, wcs=wcs)
    else:
        m = galactic_mask(args.healpix, geometry, args.apod_deg, args.field)
        write_map(args.out, m, geometry, cards, unit="", wcs=wcs)
    if not args.quiet:
        print(f"wrote {args.out} ({geometry.shape[0]} x {geometry.shape[1]} CAR pixels)")
    return 0
