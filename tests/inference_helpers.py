"""Small synthetic measurements, tables and likelihood files for the inference tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

L8 = np.array([30.0, 55.0, 85.0, 125.0, 175.0, 250.0, 350.0, 475.0])
EDGES8 = np.array([20.0, 40.0, 70.0, 100.0, 150.0, 200.0, 300.0, 400.0, 550.0])


def corr_cov(sd, rho=0.3):
    n = len(sd)
    R = rho ** np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    return R * np.outer(sd, sd)


def write_measurement(path, L, clkk, cov, **extra):
    d = {"L_centers": np.asarray(L).tolist(), "clkk": np.asarray(clkk).tolist(),
         "cov": np.asarray(cov).tolist()}
    for k, v in extra.items():
        d[k] = v.tolist() if isinstance(v, np.ndarray) else v
    Path(path).write_text(json.dumps(d))
    return Path(path)


def write_table(path, L, values, header="L clkk"):
    np.savetxt(path, np.column_stack([L, values]), header=header)
    return Path(path)


def write_yaml(path, cfg):
    Path(path).write_text(yaml.safe_dump(cfg, sort_keys=False))
    return Path(path)


def synthetic_grid(path, L=L8, edges=EDGES8, z=None, dz=None, dz_convention=None):
    """A smooth (z_mid, Δz) grid whose shape changes with Δz (breaks the amplitude degeneracy):
    C = 1e-3 (z/8)^2.5 (Δz/3)^1.5 (L/100)^(−0.5 + 0.4 ln(Δz/3))."""
    z = np.linspace(5.0, 12.0, 15) if z is None else z
    dz = np.geomspace(0.5, 8.0, 14) if dz is None else dz
    Z, D, LL = np.meshgrid(z, dz, L, indexing="ij")
    vals = 1e-3 * (Z / 8) ** 2.5 * (D / 3) ** 1.5 * (LL / 100) ** (-0.5 + 0.4 * np.log(D / 3))
    arrs = dict(z_mid=z, dz=dz, L_centers=L, L_edges=edges, clkk_reion=vals,
                d3000_pksz=2.0 * (z[:, None] / 8) * (dz[None, :] / 3) ** 0.47 + 0 * D[..., 0],
                convention=np.array("ksztri"))
    if dz_convention is not None:
        arrs["dz_convention"] = np.array(dz_convention)
    np.savez(path, **arrs)
    return Path(path), vals


def grid_model(z, dz, L=L8):
    return 1e-3 * (z / 8) ** 2.5 * (dz / 3) ** 1.5 * (L / 100) ** (-0.5 + 0.4 * np.log(dz / 3))


def hpd_limits(x, p, mass=0.95):
    """Equal-density (highest-density) interval of a 1D density on a grid (getdist's definition)."""
    p = p / p.sum()
    order = np.argsort(p)[::-1]
    keep = order[: np.searchsorted(np.cumsum(p[order]), mass) + 1]
    return float(x[keep].min()), float(x[keep].max())


def quantile(x, p, q):
    c = np.cumsum(p) / p.sum()
    return float(np.interp(q, c, x))


def tiny_amplitude_run(d, seed=1, scale=1.0, steps=200):
    """Inputs of a one-parameter analysis (amplitude A of a table, 8 bins) in folder ``d`` and
    the argv of a short ``ksztri sample`` into ``d/run`` (8 walkers, ``steps`` steps: about a
    second). ``scale`` multiplies the data, so two runs give different limits."""
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    t = (L8 / 100) ** -0.7
    C = corr_cov(0.3 * t)
    data = scale * t + np.random.default_rng(seed).multivariate_normal(np.zeros(8), C)
    write_measurement(d / "m.json", L8, data, C, n_sims=100, L_edges=EDGES8)
    write_table(d / "t.txt", L8, t)
    lik = write_yaml(d / "l.yaml", {
        "measurement": "m.json",
        "components": [{"name": "ksz", "template": {"table": "t.txt"}, "amplitude": "A_kSZ"}],
        "params": {"A_kSZ": {"uniform": [0, 10]}},
        "sampler": {"walkers": 8, "max_steps": steps, "seed": seed, "check_every": 50}})
    return ["sample", "--likelihood", str(lik), "--out", str(d / "run"), "--quiet"]
