"""Command-line error paths: one line on stderr, exit code 2, and no partial output folder."""

import json
import os

import pytest

from ksztri_infer.cli import main
from ksztri_infer.flatsky import atomic_dir
from ksztri_infer.sky import simulate

SKY = {"geometry": {"shape": [48, 48], "res_arcmin": 1.0}, "lmax": 8000, "seed": 2,
       "mask": {"apod_arcmin": 5.0}, "instrument": {"channels": ["f090", "f150", "p353"]}}
SMALL_SRC = {"instrument": "act_dr6_like", "filter": {"smooth_window": 31},
             "clusters": {"enabled": False}}
SMALL_ILC = {"lmax": 5000.0, "smoothing": {"window": 31}}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    simulate(SKY, d / "sky")
    for name, cfg in (("sky.yaml", SKY), ("src.yaml", SMALL_SRC), ("ilc.yaml", SMALL_ILC)):
        (d / name).write_text(json.dumps(cfg))  # JSON is YAML
    (d / "a_file").write_text("not a folder")
    return d


def _args(cmd, d, out):
    if cmd == "simulate":
        return ["simulate", "--config", str(d / "sky.yaml"), "--out", str(out), "--quiet"]
    cfg = d / ("src.yaml" if cmd == "sources" else "ilc.yaml")
    return [cmd, "--config", str(cfg), "--maps", str(d / "sky"), "--out", str(out)]


def _one_error_line(capsys, cmd):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"ksztri {cmd}: error: ")
    return err[0]


@pytest.mark.parametrize("cmd", ["simulate", "sources", "ilc"])
def test_out_below_a_file_is_one_line_and_exit_2(cmd, files, capsys):
    out = files / "a_file" / "out"
    assert main(_args(cmd, files, out)) == 2
    line = _one_error_line(capsys, cmd)
    assert "a_file" in line
    assert (files / "a_file").is_file()


@pytest.mark.parametrize("cmd", ["simulate", "sources", "ilc"])
@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_out_is_one_line_and_exit_2(cmd, files, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert main(_args(cmd, files, ro / "out")) == 2
        assert "Permission denied" in _one_error_line(capsys, cmd)
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize("cmd", ["sources", "ilc"])
def test_missing_maps_folder(cmd, files, tmp_path, capsys):
    args = _args(cmd, files, tmp_path / "out")
    args[args.index("--maps") + 1] = str(tmp_path / "nowhere")
    assert main(args) == 2
    assert "nowhere" in _one_error_line(capsys, cmd)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("cmd", ["simulate", "sources", "ilc"])
def test_missing_config_file(cmd, files, tmp_path, capsys):
    args = _args(cmd, files, tmp_path / "out")
    args[args.index("--config") + 1] = str(tmp_path / "missing.yaml")
    assert main(args) == 2
    assert "missing.yaml" in _one_error_line(capsys, cmd)
    assert not (tmp_path / "out").exists()


def test_missing_mask_file_for_sources(files, tmp_path, capsys):
    cfg = dict(SMALL_SRC, filter={"mask_file": "no_mask.fits"})
    (tmp_path / "c.yaml").write_text(json.dumps(cfg))
    rc = main(["sources", "--config", str(tmp_path / "c.yaml"), "--maps", str(files / "sky"),
               "--out", str(tmp_path / "out")])
    assert rc == 2
    assert "no_mask.fits" in _one_error_line(capsys, "sources")


def test_multi_line_messages_become_one_line(files, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("geometry: [1, 2\nlmax: : :\n")  # invalid YAML: a multi-line parser error
    assert main(["simulate", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "not valid YAML" in _one_error_line(capsys, "simulate")


# ----------------------------------------------------------------- atomic_dir
@pytest.mark.parametrize("cmd", ["simulate", "sources", "ilc"])
def test_failure_while_writing_leaves_no_output_folder(cmd, files, tmp_path, monkeypatch):
    from astropy.io import fits

    real, calls = fits.PrimaryHDU.writeto, {"n": 0}

    def flaky(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(28, "No space left on device")
        return real(self, *a, **k)

    monkeypatch.setattr(fits.PrimaryHDU, "writeto", flaky)
    out = tmp_path / "deep" / "er" / "out"
    assert main(_args(cmd, files, out)) == 2
    assert calls["n"] == 3
    assert not (tmp_path / "deep").exists()  # nor the parent folders it had to create


def test_atomic_dir_success_failure_and_existing_folder(tmp_path):
    out = tmp_path / "a" / "b"
    with pytest.raises(RuntimeError), atomic_dir(out) as tmp:
        (tmp / "x.txt").write_text("1")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with atomic_dir(out) as tmp:
        (tmp / "sub").mkdir()
        (tmp / "sub" / "x.txt").write_text("1")
        assert not out.exists()  # nothing visible until the end
    assert (out / "sub" / "x.txt").read_text() == "1"
    (out / "keep.txt").write_text("k")
    with atomic_dir(out) as tmp:
        (tmp / "sub").mkdir()
        (tmp / "sub" / "x.txt").write_text("2")
    assert (out / "sub" / "x.txt").read_text() == "2" and (out / "keep.txt").read_text() == "k"
    assert sorted(p.name for p in out.parent.iterdir()) == ["b"]  # no temporary left
    with pytest.raises(ValueError, match="not a folder"):
        with atomic_dir(out / "keep.txt"):
            pass


# ----------------------------------------------------------------- the one error path (cli.main)
def _fake_run(monkeypatch, exc):
    def run(args):
        raise exc

    monkeypatch.setattr("ksztri_infer.commands.report.run", run)
    return ["report", "--chains", "c", "--out", "r.md"]


def test_internal_error_is_one_line_exit_1_with_the_debug_hint(monkeypatch, capsys):
    monkeypatch.delenv("KSZTRI_DEBUG", raising=False)
    argv = _fake_run(monkeypatch, RuntimeError("deep\n  inside"))
    assert main(argv) == 1
    line = _one_error_line_any(capsys)
    assert line == ("ksztri report: internal error: RuntimeError: deep inside "
                    "(set KSZTRI_DEBUG=1 or pass --debug for the traceback)")


def _one_error_line_any(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("how", ["env", "flag"])
def test_debug_switch_reraises_with_the_traceback(monkeypatch, how):
    argv = _fake_run(monkeypatch, KeyError("x"))
    if how == "env":
        monkeypatch.setenv("KSZTRI_DEBUG", "1")
    else:
        monkeypatch.delenv("KSZTRI_DEBUG", raising=False)
        argv = ["--debug", *argv]
    with pytest.raises(KeyError):
        main(argv)


def test_debug_off_values(monkeypatch, capsys):
    for value in ("", "0", "false", "no"):
        monkeypatch.setenv("KSZTRI_DEBUG", value)
        assert main(_fake_run(monkeypatch, KeyError("x"))) == 1
        capsys.readouterr()


def test_user_errors_are_one_line_exit_2(monkeypatch, capsys):
    monkeypatch.delenv("KSZTRI_DEBUG", raising=False)
    assert main(_fake_run(monkeypatch, ValueError("bad value\nof key x:\n\tsee here"))) == 2
    assert _one_error_line_any(capsys) == "ksztri report: error: bad value of key x: see here"
    assert main(_fake_run(monkeypatch, FileNotFoundError(2, "No such file or directory", "in.fits"))) == 2
    assert _one_error_line_any(capsys) == "ksztri report: error: No such file or directory: in.fits"


def test_ctrl_c_is_one_line_exit_130(monkeypatch, capsys):
    monkeypatch.delenv("KSZTRI_DEBUG", raising=False)
    assert main(_fake_run(monkeypatch, KeyboardInterrupt())) == 130
    assert _one_error_line_any(capsys) == "ksztri report: interrupted"


def test_library_warnings_are_captured_not_printed(monkeypatch, capsys):
    import warnings

    monkeypatch.delenv("KSZTRI_DEBUG", raising=False)

    def run(args):
        warnings.warn("astropy says: the header is odd", UserWarning, stacklevel=1)
        warnings.warn("overflow encountered", RuntimeWarning, stacklevel=1)
        print("done")
        return 0

    monkeypatch.setattr("ksztri_infer.commands.report.run", run)
    argv = ["report", "--chains", "c", "--out", "r.md"]
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and cap.out == "done\n"
    monkeypatch.setenv("KSZTRI_DEBUG", "1")  # the debug switch shows them
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")
        assert main(argv) == 0
    assert [str(w.message) for w in shown] == ["astropy says: the header is odd", "overflow encountered"]


def test_top_level_usage_errors_are_one_line(capsys):
    for argv in (["nosuch"], ["--bogus"], ["--debug", "nosuch"]):
        assert main(argv) == 2
        line = _one_error_line_any(capsys)
        assert line.startswith("ksztri: error: ") and argv[-1] in line
    assert main([]) == 1  # no command: the help, exit 1
    assert "usage: ksztri" in capsys.readouterr().out
