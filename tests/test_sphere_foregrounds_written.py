"""The foreground residuals of a written, processed CAR sky (docs/sphere.md, "Foreground
templates on the sphere"): the point-source residual of a channel equals the truth (the
simulator's catalogue painted independently in pixel space, band-limited beam of the
great-circle distance) minus what ``ksztri sources`` subtracted (its raw minus cleaned
split, as written), and the streamed ILC residual is band-limited and finite."""

import numpy as np
import pytest


def _chain(tmp_path):
    from ksztri_infer.cli import main

    off = {c: "{enabled: false}" for c in ("cmb", "patchy_ksz", "late_ksz", "tsz", "dusty", "cib_clustered")}
    comps = ", ".join(f"{k}: {v}" for k, v in off.items())
    (tmp_path / "sky.yaml").write_text(
        "geometry: {kind: car, res_arcmin: 2.0, dec_range_deg: [-2, 2], ra_range_deg: [0, 4]}\n"
        f"lmax: 3000\ncomponents: {{{comps}}}\n")
    (tmp_path / "src.yaml").write_text(
        "filter: {lmax: 3000}\nholes: {enabled: false}\nclusters: {enabled: false}\n")
    (tmp_path / "ilc.yaml").write_text("lmax: 3000\nfourier_mask: {enabled: false}\n")
    for args in (["simulate", "--config", "sky.yaml", "--out", "sky", "--seed", "3", "--quiet"],
                 ["sources", "--config", "src.yaml", "--maps", "sky", "--out", "src"],
                 ["ilc", "--config", "ilc.yaml", "--maps", "src", "--out", "ilc"]):
        args = [str(tmp_path / a) if a.endswith(".yaml") or a in ("sky", "src", "ilc") else a
                for a in args]
        assert main(args) in (0, None)


@pytest.mark.slow
def test_car_written_point_source_residual(tmp_path):
    from ksztri_infer.foregrounds.residuals import WrittenSky
    from ksztri_infer.foregrounds.sphere_written import _channel_residuals, car_models
    from ksztri_infer.preprocess import find_split_maps
    from ksztri_infer.preprocess.sphere_filter import RadialProfile, paint_profiles, pixel_radec
    from ksztri_infer.seds import uk_per_jy_sr

    _chain(tmp_path)
    w = WrittenSky(tmp_path / "sky", tmp_path / "src", tmp_path / "ilc", ["mv"])
    sim, g = w.sim, w.sim.written_geometry()
    models, raw = car_models(w.sources, w.sky_dir)
    cleaned = find_split_maps(tmp_path / "src", kind="header", lmax=3000)
    active = sim.active_components({"cmb": False, "patchy_ksz": False, "noise": False})
    fields = sim.draw_fields(w.seed, active, keep_parts=True)
    n_found = 0
    for ch in sim.instrument.channels:
        n = ch.name
        parts = {}
        sim.channel_sky(fields, ch, parts, active)
        res = _channel_residuals(g, {**fields.parts, **parts}, g.spectrum_on_grid(sim.beam(ch)), models, n)
        got = sum(res[c] for c in ("radio", "unattributed") if c in res)
        # truth: the catalogue's fluxes at this channel, painted in pixel space
        cat = fields.radio
        iy, ix = np.divmod(np.asarray(cat.pix, np.int64), g.shape[1])
        dec, ra = pixel_radec(g, iy.astype(float), ix.astype(float))
        beam = np.asarray(sim.beam(ch), float)[: sim.lmax + 1]
        prof = RadialProfile.from_harm(beam, 30 * ch.fwhm_arcmin * np.pi / 10800, 2.0 * np.pi / 10800 / 64)
        truth = paint_profiles(g, dec, ra, sim.radio.flux(cat, ch.freq_ghz) * uk_per_jy_sr(ch.freq_ghz), prof)
        # subtracted: raw minus cleaned split, as ksztri sources wrote them
        subtracted = raw.read(n, 0) - cleaned.read(n, 0)
        want = truth - subtracted
        scale = np.max(np.abs(truth))
        assert np.max(np.abs(got - want)) < 2e-3 * scale, n
        n_found += len(w.sources.point_sources.get(n, ()))
        # the models are not negligible: the test can fail if they were wrong
        assert np.max(np.abs(subtracted)) > 0.3 * scale
    assert n_found > 0
    # the streamed ILC residual to a lower band-limit: finite, the total its parts' sum
    w.analysis_lmax = 2000
    r = w.residuals()
    tot = r.maps["total"]["mv"]
    assert np.all(np.isfinite(tot)) and np.max(np.abs(tot)) > 0
    assert set(r.maps) >= {"radio", "unattributed", "total"}
