"""One writer per output (ksztri_infer/locking.py): a second run into a busy output refuses
with one line, a killed run's lock is taken over, every run removes its lock."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from inference_helpers import EDGES8, L8, corr_cov, synthetic_grid, write_measurement, write_yaml

from ksztri_infer.cli import main
from ksztri_infer.locking import OutputLocked, lock_path, output_lock, read_lock

REPO = Path(__file__).resolve().parents[1]
LINUX_PROC = Path("/proc/self/ns/pid").exists() and Path("/proc/sys/kernel/random/boot_id").exists()


def _likelihood(d: Path) -> Path:
    """A tiny sampling problem (a few seconds for 40 steps)."""
    from inference_helpers import grid_model

    synthetic_grid(d / "g.npz")
    truth = grid_model(8.5, 2.5)
    write_measurement(d / "m.json", L8, truth, corr_cov(0.15 * truth, rho=0.2), L_edges=EDGES8, n_sims=200)
    return write_yaml(d / "l.yaml", {
        "measurement": "m.json",
        "components": [{"name": "ksz", "template": {"grid": "g.npz"}, "amplitude": "A_kSZ"}],
        "params": {"A_kSZ": {"uniform": [0, 3]}, "z_mid": {"uniform": [6, 11]}, "dz": {"uniform": [0.6, 7]}},
        "sampler": {"walkers": 8, "max_steps": 40, "seed": 7, "check_every": 20, "tau_factor": 1000}})


def _sample(lik, out):
    return ["sample", "--likelihood", str(lik), "--out", str(out), "--quiet"]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _write_lock(path: Path, **info) -> str:
    text = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": "then",
                       "command": "ksztri sample", **info})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return text


# ----------------------------------------------------------------- the library
def test_lock_file_beside_the_output_holds_pid_host_and_start(tmp_path):
    out = tmp_path / "a" / "b" / "out"
    with output_lock(out, "ksztri measure") as lock:
        assert lock.path == tmp_path / "a" / "b" / "out.lock" == lock_path(out)
        info = read_lock(lock.path)
        assert info["pid"] == os.getpid() and info["host"] == socket.gethostname()
        assert info["command"] == "ksztri measure" and info["started"][:2] == "20"
        with pytest.raises(OutputLocked, match=f"output {out} is in use by another run: pid {os.getpid()} "
                           f"on host {socket.gethostname()}"):
            output_lock(out).acquire()
        assert not out.exists()  # the lock is never inside the output
    assert list(tmp_path.iterdir()) == []  # the lock and the folders made for it are gone
    assert lock_path(tmp_path / "x" / ".." / "y") == tmp_path / "y.lock"  # one lock per output


def test_lock_of_a_file_output(tmp_path):
    with output_lock(tmp_path / "grid.npz") as lock:
        assert lock.path == tmp_path / "grid.npz.lock"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("stale", ["dead_pid", "pid_reused", "rebooted", "unreadable_old"])
def test_stale_locks_are_taken_over_with_one_log_line(tmp_path, stale, caplog):
    if stale in ("pid_reused", "rebooted") and not LINUX_PROC:
        pytest.skip("needs Linux /proc (process start times, boot id)")
    out = tmp_path / "out"
    path = lock_path(out)
    if stale == "dead_pid":
        proc = subprocess.Popen([sys.executable, "-c", "pass"])
        proc.wait()
        _write_lock(path, pid=proc.pid)  # a pid that ran and has ended
    elif stale == "pid_reused":
        _write_lock(path, process_start="1")  # this pid, but not the process that took it
    elif stale == "rebooted":
        _write_lock(path, boot_id="another-boot")
    else:
        path.write_text("")
        old = time.time() - 600
        os.utime(path, (old, old))
    with caplog.at_level(logging.WARNING, logger="ksztri_infer.locking"):
        with output_lock(out, "ksztri sample") as lock:
            assert read_lock(path)["command"] == "ksztri sample" and lock.held
    lines = [r.getMessage() for r in caplog.records if r.name == "ksztri_infer.locking"]
    assert len(lines) == 1 and "took over the lock" in lines[0] and str(path) in lines[0], lines
    assert not path.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("live", ["other_host", "unreadable_young", "this_process"])
def test_live_or_unknown_locks_are_not_taken_over(tmp_path, live):
    out = tmp_path / "out"
    path = lock_path(out)
    if live == "other_host":
        text = _write_lock(path, pid=1, host="node-17.cluster")
        match = "pid 1 on host node-17.cluster, started then"
    elif live == "unreadable_young":
        path.write_text(text := "")
        match = "just starting"
    else:
        text = _write_lock(path)
        match = f"pid {os.getpid()}"
    with pytest.raises(OutputLocked, match=match):
        output_lock(out).acquire()
    assert path.read_text() == text  # left alone


def test_release_keeps_a_lock_that_is_no_longer_ours(tmp_path):
    lock = output_lock(tmp_path / "out").acquire()
    lock.path.write_text("someone else's")
    lock.release()
    assert lock.path.read_text() == "someone else's"


def test_take_over_puts_back_a_lock_that_changed_meanwhile(tmp_path):
    lock = output_lock(tmp_path / "out")
    fresh = _write_lock(lock.path, command="a live run that has just started")
    assert lock._take_over(seen="the stale content read before") is False
    assert lock.path.read_text() == fresh and sorted(p.name for p in tmp_path.iterdir()) == ["out.lock"]


# ----------------------------------------------------------------- the commands
def test_second_sample_refuses_while_the_first_lives_then_takes_over_its_lock(tmp_path, capsys, caplog):
    """A run holding the lock in another process (started as `ksztri sample` would, then
    stuck): the second run refuses at once, writing nothing; after the first is killed
    (SIGKILL: it could not remove its lock) the next run takes the lock over and runs."""
    lik = _likelihood(tmp_path)
    out = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom ksztri_infer.locking import output_lock\n"
         f"lock = output_lock({str(out)!r}, 'ksztri sample').acquire()\nprint('held', flush=True)\n"
         "time.sleep(120)\n"],
        stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(_sample(lik, out)) == 2
        line = _one_line(capsys)
        assert line.startswith("ksztri sample: error: output ") and str(out) in line
        assert f"pid {holder.pid} on host {socket.gethostname()}" in line
        assert not out.exists()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert lock_path(out).exists()  # a killed run leaves its lock
    with caplog.at_level(logging.WARNING, logger="ksztri_infer.locking"):
        assert main(_sample(lik, out)) == 0
    assert any(f"pid {holder.pid} is not running" in r.getMessage() for r in caplog.records)
    assert (out / "chain.h5").is_file() and not lock_path(out).exists()
    assert not [p for p in tmp_path.rglob("*.lock")]


def test_runs_leave_no_lock_behind_also_on_error_and_ctrl_c(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("KSZTRI_DEBUG", raising=False)
    sky = {"geometry": {"shape": [32, 32], "res_arcmin": 1.0}, "lmax": 6000, "seed": 2,
           "mask": {"apod_arcmin": 5.0}, "instrument": {"channels": ["f090", "f150"]}}
    write_yaml(tmp_path / "sky.yaml", sky)
    assert main(["simulate", "--config", str(tmp_path / "sky.yaml"), "--out", str(tmp_path / "sky"),
                 "--quiet"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sky", "sky.yaml"]
    for exc, rc in ((ValueError("bad map"), 2), (KeyboardInterrupt(), 130), (RuntimeError("bug"), 1)):
        def boom(*a, exc=exc, **k):
            assert lock_path(tmp_path / "ilc").exists()  # held while the library runs
            raise exc

        monkeypatch.setattr("ksztri_infer.preprocess.ilc_maps.run_ilc", boom)
        assert main(["ilc", "--maps", str(tmp_path / "sky"), "--out", str(tmp_path / "ilc")]) == rc
        capsys.readouterr()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["sky", "sky.yaml"]


def test_measure_refuses_a_busy_output_before_reading_anything(tmp_path, capsys):
    out = tmp_path / "m"
    with output_lock(out, "ksztri measure"):
        assert main(["measure", "--maps", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
        assert f"output {out} is in use" in _one_line(capsys)
    assert list(tmp_path.iterdir()) == []


def test_a_lock_from_another_pid_namespace_is_not_taken_over(tmp_path):
    """The same host name, pids of another container: its pid cannot be checked here."""
    if not LINUX_PROC:
        pytest.skip("needs Linux /proc (pid namespaces)")
    path = lock_path(tmp_path / "out")
    text = _write_lock(path, pid=999_999, pid_namespace="pid:[1]")
    with pytest.raises(OutputLocked, match="pid 999999"):
        output_lock(tmp_path / "out").acquire()
    assert path.read_text() == text
