"""The foreground residuals of a written, processed CAR sky (docs/sphere.md, "Foreground
templates on the sphere"): the point-source residual of a channel equals the truth (the
simulator's catalogue summed directly as the Legendre series of its band-limited beam at
each pixel's great-circle distance) minus what ``ksztri sources`` subtracted (its raw minus
cleaned split, as written), and the streamed ILC residual to a lower band-limit is finite."""

import numpy as np
import pytest
from numpy.polynomial import legendre


def _chain(tmp_path):
    from ksztri_infer.cli import main

    off = {c: "{enabled: false}" for c in ("cmb", "patchy_ksz", "late_ksz", "tsz", "dusty", "cib_clustered")}
    comps = ", ".join(f"{k}: {v}" for k, v in off.items())
    (tmp_path / "sky.yaml").write_text(
        "geometry: {kind: car, res_arcmin: 2.0, dec_range_deg: [-1.5, 1.5], ra_range_deg: [0, 3]}\n"
        f"lmax: 2500\ncomponents: {{{comps}}}\n")
    (tmp_path / "src.yaml").write_text(
        "filter: {lmax: 2500}\nholes: {enabled: false}\nclusters: {enabled: false}\n")
    (tmp_path / "ilc.yaml").write_text("lmax: 2500\nfourier_mask: {enabled: false}\n")
    for args in (["simulate", "--config", "sky.yaml", "--out", "sky", "--seed", "3", "--quiet"],
                 ["sources", "--config", "src.yaml", "--maps", "sky", "--out", "src"],
                 ["ilc", "--config", "ilc.yaml", "--maps", "src", "--out", "ilc"]):
        args = [args[0]] + [str(tmp_path / a) if a.endswith(".yaml") or a in ("sky", "src", "ilc") else a
                            for a in args[1:]]
        assert main(args) in (0, None)


@pytest.mark.slow
def test_car_written_point_source_residual(tmp_path):
    from ksztri_infer.foregrounds.residuals import WrittenSky
    from ksztri_infer.foregrounds.sphere_written import _channel_residuals, car_models
    from ksztri_infer.preprocess import find_split_maps
    from ksztri_infer.preprocess.sphere_filter import pixel_radec
    from ksztri_infer.seds import uk_per_jy_sr

    _chain(tmp_path)
    w = WrittenSky(tmp_path / "sky", tmp_path / "src", tmp_path / "ilc", ["mv"])
    sim, g = w.sim, w.sim.written_geometry()
    models, raw = car_models(w.sources, w.sky_dir)
    cleaned = find_split_maps(tmp_path / "src", kind="header", lmax=2500)
    active = sim.active_components({"cmb": False, "patchy_ksz": False, "noise": False})
    fields = sim.draw_fields(w.seed, active, keep_parts=True)
    n_found = 0
    for ch in sim.instrument.channels:
        n = ch.name
        if not len(w.sources.point_sources.get(n, ())):
            continue  # (the ILC residual below covers every channel)
        parts = {}
        sim.channel_sky(fields, ch, parts, active)
        res = _channel_residuals(g, {**fields.parts, **parts}, g.spectrum_on_grid(sim.beam(ch)), models, n)
        got = sum(res[c] for c in ("radio", "unattributed") if c in res)
        # truth: the catalogue's fluxes at this channel, S u Σ_ℓ (2ℓ+1)/4π B_ℓ P_ℓ(cos θ) summed
        # directly over sources × pixels (Legendre series, not the simulator's alms)
        cat = fields.radio
        iy, ix = np.divmod(np.asarray(cat.pix, np.int64), g.shape[1])
        sdec, sra = pixel_radec(g, iy.astype(float), ix.astype(float))
        py, px = (a.ravel() for a in np.indices(g.shape)[:, ::3, ::3])  # every 3rd pixel: cost
        pdec, pra = pixel_radec(g, py.astype(float), px.astype(float))
        cos = np.clip(np.sin(pdec)[:, None] * np.sin(sdec)[None] + np.cos(pdec)[:, None] * np.cos(sdec)[None]
                      * np.cos(pra[:, None] - sra[None]), -1.0, 1.0)
        ell = np.arange(sim.lmax + 1)
        coef = (2 * ell + 1) / (4 * np.pi) * np.asarray(sim.beam(ch), float)[: sim.lmax + 1]
        amps = sim.radio.flux(cat, ch.freq_ghz) * uk_per_jy_sr(ch.freq_ghz)
        truth = legendre.legval(cos, coef) @ amps
        # subtracted: raw minus cleaned split, as ksztri sources wrote them
        subtracted = (raw.read(n, 0) - cleaned.read(n, 0))[py, px]
        want = truth - subtracted
        scale = np.max(np.abs(truth))
        assert np.max(np.abs(got[py, px] - want)) < 1e-6 * scale, n
        n_found += 1
        # the models are not negligible: the test can fail if they were wrong
        assert np.max(np.abs(subtracted)) > 0.3 * scale
    assert n_found > 0
    # the streamed ILC residual to a lower band-limit: finite, the total its parts' sum
    w.analysis_lmax = 1800
    r = w.residuals()
    tot = r.maps["total"]["mv"]
    assert np.all(np.isfinite(tot)) and np.max(np.abs(tot)) > 0
    assert set(r.maps) >= {"radio", "unattributed", "total"}
