"""The README's commands: every command it names has a complete --help, and the example
commands that need no maps run as written (the demo itself runs in .ci/run)."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _commands():
    text = README.read_text()
    return sorted(set(re.findall(r"^\s+ksztri ([a-z]+)", text, flags=re.M)))


def test_every_readme_command_has_help(capsys):
    from ksztri_infer.cli import main

    names = _commands()
    assert {
        "simulate",
        "sources",
        "ilc",
        "measure",
        "templates",
        "sample",
        "report",
        "forecast",
        "bench",
        "demo",
    } <= set(names)
    for name in names:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        out = capsys.readouterr().out
        assert "usage: ksztri " + name in out and len(out.splitlines()) > 4, name


def _run(line, cwd):
    argv = shlex.split(line)
    assert argv[0] == "ksztri"
    proc = subprocess.run(
        [sys.executable, "-m", "ksztri_infer.cli", *argv[1:]],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, (line, proc.stderr[-2000:])


@pytest.mark.slow
def test_readme_bandpower_and_forecast_examples_run(tmp_path):
    text = README.read_text()
    repo = README.parent
    lines = [
        ln.strip()
        for ln in text.splitlines()
        if ln.strip().startswith(
            (
                "ksztri sample --likelihood likelihoods/",
                "ksztri report --chains chains/",
                "ksztri forecast --experiment so_baseline",
            )
        )
    ]
    assert len(lines) == 3, lines
    work = tmp_path / "w"
    work.mkdir()
    (work / "likelihoods").symlink_to(repo / "likelihoods")
    for line in lines:
        _run(line, work)
    assert (work / "chains" / "example" / "summary.json").is_file()
    assert (work / "chains" / "example" / "report.md").is_file()
    assert (work / "fc" / "forecast.json").is_file()
