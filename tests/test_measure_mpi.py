"""A 2-rank MPI measurement gives the numbers of the serial one (skipped without MPI)."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml
from measure_helpers import make_ilc_dir


def _mpiexec():
    exe = shutil.which("mpiexec")
    if exe is None:
        return None, "no mpiexec on PATH (Debian: apt-get install openmpi-bin)"
    try:
        import mpi4py  # noqa: F401
    except ImportError:
        return None, "mpi4py is not installed (pip install 'ksztri_infer[mpi]')"
    out = subprocess.run([exe, "--version"], capture_output=True, text=True).stdout
    extra = ["--allow-run-as-root", "--oversubscribe"] if "Open MPI" in out or "OpenRTE" in out else []
    return [exe, *extra], ""


@pytest.mark.slow
def test_two_rank_mpi_equals_serial(tmp_path):
    cmd, why = _mpiexec()
    if cmd is None:
        pytest.skip(why)
    maps = tmp_path / "ilc"
    make_ilc_dir(maps, seed=21)
    cfg = {
        "lmin": 2000,
        "lmax": 3500,
        "L_edges": [150.0, 300.0, 450.0],
        "filter": {"pksz": "flat"},
        "sims": {"n_rdn0": 4, "n_cov": 8, "n_transfer": 2, "n_n1": 0},
    }
    results = {}
    for kind, prefix in (("serial", []), ("mpi", [*cmd, "-n", "2"])):
        c = dict(cfg, executor={"kind": kind})
        path = tmp_path / f"{kind}.yaml"
        path.write_text(yaml.safe_dump(c))
        out = tmp_path / kind
        env = dict(os.environ, KSZTRI_FFT_THREADS="1", OMPI_MCA_rmaps_base_oversubscribe="1")
        proc = subprocess.run(
            [
                *prefix,
                sys.executable,
                "-m",
                "ksztri_infer.cli",
                "measure",
                "--maps",
                str(maps),
                "--out",
                str(out),
                "--config",
                str(path),
                "--quiet",
                "--no-plots",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        results[kind] = json.loads((out / "measurement.json").read_text())
    for key in ("clkk", "clkk_err", "rdn0", "mcn0", "transfer"):
        np.testing.assert_allclose(results["mpi"][key], results["serial"][key], rtol=1e-9, err_msg=key)


@pytest.mark.slow
def test_sampler_mpi_pool_gives_the_serial_chain(tmp_path):
    """`sampler.pool: mpi` (an mpi4py.futures pool of 2 workers) gives the serial chain."""
    cmd, why = _mpiexec()
    if cmd is None:
        pytest.skip(why)
    from pathlib import Path

    from ksztri_infer.likelihoods import __file__ as lik_init

    src = Path(lik_init).parent
    for f in ("example_power_law.yaml", "bandpowers.json", "ksz_template.txt", "fg_template.txt"):
        shutil.copy(src / f, tmp_path / f)
    base = yaml.safe_load((tmp_path / "example_power_law.yaml").read_text())
    summaries = {}
    for pool, prefix in (("none", []), ("mpi", [*cmd, "-n", "3", sys.executable, "-m", "mpi4py.futures"])):
        d = dict(
            base, sampler=dict(base["sampler"], max_steps=200, **({"pool": "mpi"} if pool == "mpi" else {}))
        )
        path = tmp_path / f"{pool}.yaml"
        path.write_text(yaml.safe_dump(d))
        run = (
            prefix
            + ([] if prefix else [sys.executable])
            + [
                "-m",
                "ksztri_infer.cli",
                "sample",
                "--likelihood",
                str(path),
                "--out",
                str(tmp_path / pool),
                "--quiet",
            ]
        )
        proc = subprocess.run(
            run, capture_output=True, text=True, timeout=300, env=dict(os.environ, KSZTRI_FFT_THREADS="1")
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        summaries[pool] = json.loads((tmp_path / pool / "summary.json").read_text())
    for p in ("A_fg", "z_mid", "dz"):
        assert summaries["mpi"]["params"][p]["mean"] == pytest.approx(
            summaries["none"]["params"][p]["mean"], rel=1e-10
        )
