"""The inputs of a foreground template, the first steps of its flow
(``docs/foregrounds.md``, "The flow").

* :func:`open_skies`: the realisations — ``n_sims`` simulated skies (seeds ``seed …
  seed + n_sims − 1``, cleaned by :class:`~.residuals.ResidualBuilder`) or the one written
  sky of ``data`` (:class:`~.residuals.WrittenSky`) — as a :class:`SkySet`;
* :func:`analysis_setup`: the measurement's analysis grid
  (:func:`~ksztri_infer.measure.inputs.analysis_grid`), the mask on it with its w2, w4,
  and the Fourier-mode mask, as an :class:`AnalysisGrid`;
* :func:`collect_residuals`: every sky's residual maps moved to the analysis grid
  (harmonic), its C^tot, ILC weights, numbers and (without subtraction) catalogues, as a
  :class:`ResidualSet`;
* :func:`filter_inputs`: the filter's C^tot (``filter.cl_tot_file``, read before any
  sky is made, :func:`read_cl_tot`; or the skies' mean, :func:`mean_cl_tot`),
  u² = C^pkSZ, the lensed gradient C^TT for lensing hardening and the binned fiducial
  kSZ C^KK (the ΔA reference), as :class:`FilterInputs`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import as_dict
from ..estimator import HARDENING
from ..flatsky.spectra import check_spectrum
from ..measure.inputs import analysis_grid
from ..readers import InputError, load_npz
from ..theory.filters import filter_pksz
from .residuals import ResidualBuilder, WrittenSky, sky_components

__all__ = ["SkySet", "AnalysisGrid", "ResidualSet", "FilterInputs", "open_skies", "analysis_setup",
           "collect_residuals", "mean_cl_tot", "filter_inputs", "read_cl_tot"]


@dataclass(frozen=True)
class SkySet:
    """The realisations of a template: ``source.residuals(seed)`` for each of ``seeds``
    (``base_seed`` names the Gaussian mean-field draws); ``sim`` the simulator and
    ``mask`` its mask (native grid); ``keep_catalogs``: simulated skies without
    subtraction, whose drawn catalogues give the realised Poisson term."""

    sim: object
    mask: np.ndarray
    seeds: tuple
    base_seed: int
    source: object
    keep_catalogs: bool = False

    @property
    def components(self) -> tuple:
        return sky_components(self.sim)


@dataclass(frozen=True)
class AnalysisGrid:
    """The written (``native``) and analysis (``geometry``) grids, the mask on the
    analysis grid with its w2, w4, and the Fourier-mode mask (None: off)."""

    native: object
    geometry: object
    mask: np.ndarray
    w2: float
    w4: float
    fourier_mask: np.ndarray | None


@dataclass
class ResidualSet:
    """Per sky (in the order of the seeds): ``harms[i][component][variant]`` the residual
    on the analysis grid (harmonic), ``cl_tot[i][variant]`` the full sky's ILC power,
    ``weights[i][variant]`` its ILC weights, ``info[i]`` its numbers, ``catalogs[i]`` its
    drawn catalogues (only when the skies keep them)."""

    components: tuple
    harms: list = field(default_factory=list)
    cl_tot: list = field(default_factory=list)
    weights: list = field(default_factory=list)
    info: list = field(default_factory=list)
    catalogs: list = field(default_factory=list)

    def of(self, component: str) -> list:
        """The skies' ``{variant: harmonic residual}`` of one component."""
        return [h[component] for h in self.harms]


@dataclass(frozen=True)
class FilterInputs:
    """The estimators' spectra: ``cl_tot[variant]`` (μK², ℓ-indexed), ``cl_pksz`` (u²),
    ``cl_grad`` (lensed gradient C^TT, or None without lensing hardening) and
    ``fiducial`` (the fiducial kSZ C^KK in the L bins, ``unit`` convention)."""

    cl_tot: dict
    cl_pksz: np.ndarray
    cl_grad: np.ndarray | None
    fiducial: np.ndarray


def open_skies(cfg, variants) -> SkySet:
    """The :class:`SkySet` of a validated foreground config (module doc)."""
    data = cfg.data
    if data.sky is not None:
        # the written sky itself: one realisation, its own models and ILC weights
        written = WrittenSky(data.sky, data.sources, data.ilc, variants)
        native = written.sim.written_geometry()
        if native.kernel_form == "casimir":  # CAR: residuals only to the analysis band-limit
            written.analysis_lmax = analysis_grid(native, cfg.lmax, float(cfg.L_edges[-1]), cfg.band).lmax
        return SkySet(written.sim, written.mask, (written.seed,), written.seed, written)
    from ..config import ConfigError
    from ..sky import SkySimulator

    try:
        sim = SkySimulator(as_dict(cfg.sky))
    except ConfigError as exc:
        raise ConfigError(f"config section sky: {exc}") from exc
    builder = ResidualBuilder(sim, as_dict(cfg.sources), as_dict(cfg.ilc), variants,
                              subtract=cfg.subtract, detect_in_mask=cfg.detect_in_mask)
    seeds = tuple(cfg.seed + i for i in range(cfg.n_sims))
    return SkySet(sim, builder.mask, seeds, cfg.seed, builder, keep_catalogs=not cfg.subtract)


def analysis_setup(cfg, skies: SkySet) -> AnalysisGrid:
    """The analysis grid of the config's filter on the skies' patch (module doc)."""
    native = skies.sim.written_geometry()
    geom = analysis_grid(native, cfg.lmax, float(cfg.L_edges[-1]), cfg.band)
    mask = analysis_mask(native, skies.mask, geom)
    w2, w4 = geom.wn(mask, 2), geom.wn(mask, 4)
    fm = cfg.fourier_mask
    fmask = geom.fourier_mask(fm.lx, fm.ly) if fm.enabled else None
    return AnalysisGrid(native, geom, mask, w2, w4, fmask)


def analysis_mask(native, m, geom) -> np.ndarray:
    """The mask ``m`` of the ``native`` grid on ``geom`` (band-limited, clipped to [0, 1])."""
    if geom.shape == native.shape:
        return np.asarray(m, float)
    return np.clip(geom.harm2map(native.transfer_harm(native.map2harm(m), geom)), 0.0, 1.0)


def collect_residuals(skies: SkySet, grid: AnalysisGrid, variants, progress=None,
                      processes: int = 1) -> ResidualSet:
    """Every sky's residuals on the analysis grid (module doc); ``progress(i, n)`` after
    sky i of n. ``processes`` > 1: the skies are made by that many worker processes (one
    FFT thread each), each streaming one sky at a time and sending back only its record on
    the analysis grid; a sky's numbers depend on its seed alone (named streams), so the
    result is the same for every ``processes``."""
    out = ResidualSet(skies.components)
    n = len(skies.seeds)
    args = (grid.native, grid.geometry, tuple(out.components), tuple(variants), skies.keep_catalogs)
    for i, rec in enumerate(_sky_records(skies.source, skies.seeds, args, processes)):
        out.harms.append(rec["harms"])
        out.cl_tot.append(rec["cl_tot"])
        out.weights.append(rec["weights"])
        out.info.append(rec["info"])
        if skies.keep_catalogs:
            out.catalogs.append(rec["catalogs"])
        if progress:
            progress(i + 1, n)
    return out


def sky_record(source, seed: int, args: tuple) -> dict:
    """One sky's residuals moved to the analysis grid, with its C^tot, ILC weights,
    numbers and catalogues (``args``: native and analysis geometries, components,
    variants, whether catalogues are kept)."""
    native, geom, components, variants, keep_catalogs = args
    res = source.residuals(seed)
    harms = {c: {v: native.transfer_harm(native.map2harm(res.maps[c][v]), geom) for v in variants}
             for c in components}
    return {"harms": harms, "cl_tot": res.cl_tot, "weights": res.weights, "info": res.info,
            "catalogs": res.catalogs if keep_catalogs else None}


_WORKER = {}


def _init_worker(source, args) -> None:
    import os

    os.environ["KSZTRI_FFT_THREADS"] = "1"
    _WORKER.update(source=source, args=args)


def _worker_record(seed: int) -> dict:
    return sky_record(_WORKER["source"], seed, _WORKER["args"])


def _sky_records(source, seeds, args: tuple, processes: int):
    """The skies' records in seed order: in this process, or streamed from a pool of
    spawned workers (one sky per task)."""
    processes = int(processes)
    if processes < 1:
        raise ValueError(f"processes must be ≥ 1, got {processes}")
    if processes == 1 or len(seeds) == 1:
        for seed in seeds:
            yield sky_record(source, seed, args)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=processes, mp_context=mp.get_context("spawn"),
                             initializer=_init_worker, initargs=(source, args)) as pool:
        yield from pool.map(_worker_record, seeds, chunksize=1)


def mean_cl_tot(residuals: ResidualSet, variants) -> dict:
    """The skies' mean full-sky ILC power per variant (on the shortest ℓ range)."""
    size = min(cl[v].size for cl in residuals.cl_tot for v in variants)
    return {v: np.mean([cl[v][:size] for cl in residuals.cl_tot], axis=0) for v in variants}


def filter_inputs(cfg, grid: AnalysisGrid, cl_tot: dict) -> FilterInputs:
    """The estimators' spectra of the config's filter with the C^tot ``cl_tot`` (module
    doc: ``filter.cl_tot_file``'s, :func:`read_cl_tot`, or :func:`mean_cl_tot`)."""
    lmax_grid = int(np.ceil(grid.geometry.lmap.max())) + 1
    cl_pksz = filter_pksz(cfg.filter.pksz, lmax_grid)
    cl_grad = None
    if any("lensing" in HARDENING[e.hardening] for e in cfg.estimators):
        from ..sky.cmb import cmb_spectra

        cl_grad = np.array(cmb_spectra().tt_grad)
    return FilterInputs(cl_tot, cl_pksz, cl_grad, fiducial_binned(cfg.L_edges))


def fiducial_binned(L_edges) -> np.ndarray:
    """The fiducial kSZ C^KK (``theory.fiducial_template``) rebinned to ``L_edges``."""
    from ..theory import fiducial_template

    return fiducial_template().rebin(L_edges).values


def read_cl_tot(path, variants, lrange=None) -> dict:
    """``cl_tot_<variant>`` of each variant from an npz (μK², ℓ-indexed; InputError naming
    the file). With ``lrange = (lmin, lmax)``, the filter's range, each must be finite, 1D,
    reach ``lmax`` and be > 0 there (``docs/foregrounds.md``, "Configuration")."""
    what = "config key filter.cl_tot_file:"
    z = load_npz(path, what, keys=tuple(f"cl_tot_{v}" for v in variants))
    out = {v: np.asarray(z[f"cl_tot_{v}"], float) for v in variants}
    if lrange is not None:
        lmin, lmax = int(lrange[0]), int(lrange[1])
        for v, cl in out.items():
            try:
                check_spectrum(cl, f"cl_tot_{v}", lmax=lmax, positive_range=(lmin, lmax))
            except ValueError as exc:
                raise InputError(f"{what} {path}: {exc}") from exc
    return out
