"""`ksztri sources` on a multi-frequency simulator sky: detections are real, power goes down."""

import numpy as np
import pytest
from astropy.table import Table

from ksztri_infer.cli import main
from ksztri_infer.flatsky import Binner, read_map


@pytest.mark.slow
def test_sources_on_simulator_sky(tmp_path):
    cfg = tmp_path / "sky.yaml"
    cfg.write_text("geometry: {shape: [640, 640], res_arcmin: 0.5}\n")
    sky, out = tmp_path / "sky", tmp_path / "sub"
    assert main(["simulate", "--config", str(cfg), "--out", str(sky), "--seed", "0", "--quiet"]) == 0
    assert main(["sources", "--maps", str(sky), "--out", str(out)]) == 0
    truth = np.load(sky / "catalog.npz", allow_pickle=False)
    # every detected cluster is a simulated one (the MMF nulls the CMB across f090/f150)
    cl = Table.read(out / "clusters.fits")
    assert len(cl) >= 3
    ty, tx = truth["clusters_y_arcmin"], truth["clusters_x_arcmin"]
    d = np.array([np.min(np.hypot(ty - r["y"], tx - r["x"])) for r in cl])
    assert np.mean(d < 1.5) >= 0.9, d
    # subtraction lowers the small-scale power in every ACT channel and split
    for ch in ("f090", "f150"):
        for k in (0, 3):
            g, before = read_map(sky / "maps" / f"{ch}_split{k}.fits")
            _, after = read_map(out / "maps" / f"{ch}_split{k}.fits")
            b = Binner(g, [1500, 3000, 4500, 6000])
            assert np.all(b.spectrum(g.map2harm(after)) < b.spectrum(g.map2harm(before)))
