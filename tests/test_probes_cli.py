"""Bad-input probes of the command line itself (``tests/probes.py``): usage errors of every
command, bad configs of every command that reads one, unusable ``--out`` paths and a
busy output (the lock of ``ksztri_infer/locking.py``). Each ends with exit code 2 and one
stderr line naming the offending argument, key or file, before any work, writing nothing.
"""

from __future__ import annotations

import os
import socket

import pytest
from inference_helpers import L8, corr_cov, write_measurement, write_table, write_yaml
from probes import Probe, assert_one_line_exit_2

from ksztri_infer.locking import output_lock

PROC = "/proc/ksztri_probe"  # refused as root too: nothing is stored on /proc

# ---------------------------------------------------------------- the inputs, built once
#: command -> (argv before the config, the option naming the config, argv after it)
CONFIG_COMMANDS = {
    "simulate": (["simulate"], "--config", []),
    "ilc": (["ilc", "--maps", "{d}/nowhere"], "--config", []),
    "sources": (["sources", "--maps", "{d}/nowhere"], "--config", []),
    "measure": (["measure", "--maps", "{d}/nowhere"], "--config", []),
    "templates_ksz": (["templates", "ksz"], "--config", []),
    "templates_fiducial": (["templates", "fiducial"], "--config", []),
    "templates_foreground": (["templates", "foreground"], "--config", []),
    "sample": (["sample"], "--likelihood", []),
    "forecast": (["forecast"], "--experiment", []),
}
#: command -> {case: (YAML text, key the error must name)}; "likelihood" gets a valid base
BAD_KEYS = {
    "simulate": {"unknown": ("lmaxx: 1\n", "lmaxx"), "type": ("lmax: x\n", "lmax"),
                 "inf": ("geometry: {res_arcmin: .inf}\n", "geometry.res_arcmin"),
                 "nan": ("components: {late_ksz: {slope: .nan}}\n", "components.late_ksz.slope")},
    "ilc": {"unknown": ("lmaxx: 1\n", "lmaxx"), "type": ("lmax: x\n", "lmax"),
            "inf": ("lmax: .inf\n", "lmax"), "nan": ("cib: {beta: .nan}\n", "cib.beta")},
    "sources": {"unknown": ("filterr: {}\n", "filterr"),
                "type": ("filter: {smooth_window: 1.5}\n", "filter.smooth_window"),
                "inf": ("filter: {lmin: .inf}\n", "filter.lmin"),
                "nan": ("sources: {snr_min: .nan}\n", "sources.snr_min")},
    "measure": {"unknown": ("bandd: 1\n", "bandd"), "type": ("lmin: x\n", "lmin"),
                "inf": ("band: .inf\n", "band"), "nan": ("band: .nan\n", "band")},
    "templates_ksz": {"unknown": ("filterr: {}\n", "filterr"), "type": ("filter: {lmin: x}\n", "filter.lmin"),
                      "inf": ("late: {d3000: .inf}\n", "late.d3000"),
                      "nan": ("fiducial: {z_mid: .nan}\n", "fiducial.z_mid")},
    "templates_foreground": {"unknown": ("n_simss: 1\n", "n_simss"), "type": ("n_sims: x\n", "n_sims"),
                             "inf": ("band: .inf\n", "band"),
                             "nan": ("smooth_2d_pixels: .nan\n", "smooth_2d_pixels")},
    "sample": {"unknown": ("samplerr: {}\n", "samplerr"),
               "type": ("sampler: {walkers: x}\n", "sampler.walkers"),
               "inf": ("sampler: {tau_factor: .inf}\n", "sampler.tau_factor"),
               "nan": ("L_min: .nan\n", "L_min")},
    "forecast": {"unknown": ("lmaxx: 1\n", "lmaxx"), "type": ("lmax: x\n", "lmax"),
                 "inf": ("noise_scale: .inf\n", "noise_scale"), "nan": ("f_sky: .nan\n", "f_sky")},
}
BAD_KEYS["templates_fiducial"] = BAD_KEYS["templates_ksz"]
BAD_FILES = {"syntax": "syntax.yaml", "list": "list.yaml", "dir": "dir.yaml", "missing": "missing.yaml"}

#: every command that writes: (argv with {out}, kind of output, suffix of a valid --out)
WRITERS = {
    "simulate": (["simulate", "--out", "{out}"], "folder", ""),
    "sources": (["sources", "--maps", "{d}/nowhere", "--out", "{out}"], "folder", ""),
    "ilc": (["ilc", "--maps", "{d}/nowhere", "--out", "{out}"], "folder", ""),
    "measure": (["measure", "--maps", "{d}/nowhere", "--out", "{out}"], "folder", ""),
    "templates_ksz": (["templates", "ksz", "--out", "{out}"], "file", ".npz"),
    "templates_fiducial": (["templates", "fiducial", "--out", "{out}"], "file", ".csv"),
    "templates_foreground": (["templates", "foreground", "--out", "{out}"], "file", ".npz"),
    "sample": (["sample", "--likelihood", "{d}/valid_likelihood.yaml", "--out", "{out}"], "folder", ""),
    "report": (["report", "--chains", "{d}/nowhere", "--out", "{out}"], "file", ".md"),
    "forecast": (["forecast", "--experiment", "act_dr6_like", "--out", "{out}"], "folder", ""),
    "bench": (["bench", "--grid", "64", "--out", "{out}"], "file", ".json"),
    "demo": (["demo", "--fast", "--out", "{out}"], "folder", ""),
}
LOCKED = ("simulate", "sources", "ilc", "measure", "templates_ksz", "templates_fiducial",
          "templates_foreground", "sample")


@pytest.fixture(scope="module")
def d(tmp_path_factory):
    """The probes' folder: bad configs, a file, a folder, a valid likelihood."""
    d = tmp_path_factory.mktemp("probes_cli")
    (d / "syntax.yaml").write_text("a: [1, 2\nb: : :\n")
    (d / "list.yaml").write_text("- 1\n- 2\n")
    (d / "dir.yaml").mkdir()
    (d / "a_file").write_text("not a folder")
    (d / "a_dir").mkdir()
    t = (L8 / 100) ** -0.7
    write_measurement(d / "m.json", L8, t, corr_cov(0.3 * t), n_sims=100)
    write_table(d / "t.txt", L8, t)
    base = {"measurement": "m.json",
            "components": [{"name": "ksz", "template": {"table": "t.txt"}, "amplitude": "A"}],
            "params": {"A": {"uniform": [0, 5]}}}
    write_yaml(d / "valid_likelihood.yaml", base)
    for cmd, cases in BAD_KEYS.items():
        for case, (text, _) in cases.items():
            if cmd == "sample":
                import yaml

                text = yaml.safe_dump(base, sort_keys=False) + text
            (d / f"{cmd}_{case}.yaml").write_text(text)
    return d


def _fill(argv, d, out=None):
    return tuple(a.format(d=d, out=out) for a in argv)


def _probe(d, id, argv, names, **kw):
    return Probe(id, _fill(argv, d), tuple(str(n).format(d=d) for n in names), watch=(str(d),), **kw)


# ---------------------------------------------------------------- usage errors
USAGE = [
    # missing required arguments
    ("simulate_no_out", ["simulate"], ["--out"]),
    ("ilc_no_maps", ["ilc", "--out", "{d}/o"], ["--maps"]),
    ("ilc_no_out", ["ilc", "--maps", "{d}"], ["--out"]),
    ("sources_no_maps", ["sources", "--out", "{d}/o"], ["--maps"]),
    ("sources_no_out", ["sources", "--maps", "{d}"], ["--out"]),
    ("measure_no_out", ["measure", "--maps", "{d}"], ["--out"]),
    ("measure_no_maps", ["measure", "--out", "{d}/o"], ["--maps"]),
    ("templates_ksz_no_out", ["templates", "ksz"], ["--out"]),
    ("templates_fiducial_no_out", ["templates", "fiducial"], ["--out"]),
    ("templates_foreground_no_out", ["templates", "foreground"], ["--out"]),
    ("templates_no_kind", ["templates"], ["ksz", "fiducial", "foreground"]),
    ("sample_no_likelihood", ["sample", "--out", "{d}/o"], ["--likelihood"]),
    ("sample_no_out", ["sample", "--likelihood", "{d}/valid_likelihood.yaml"], ["--out"]),
    ("report_no_chains", ["report", "--out", "{d}/r.md"], ["--chains"]),
    ("report_no_out", ["report", "--chains", "{d}"], ["--out"]),
    ("forecast_no_experiment", ["forecast", "--out", "{d}/o"], ["--experiment"]),
    ("forecast_no_out", ["forecast", "--experiment", "act_dr6_like"], ["--out"]),
    # an option without its value
    ("simulate_out_no_value", ["simulate", "--out"], ["--out", "expected one argument"]),
    ("measure_config_no_value", ["measure", "--out", "{d}/o", "--config"], ["--config"]),
    ("forecast_compare_no_value", ["forecast", "--experiment", "act_dr6_like", "--out", "{d}/o",
                                   "--compare"], ["--compare"]),
    # bad choices
    ("templates_bad_kind", ["templates", "nosuch", "--out", "{d}/x.npz"], ["nosuch", "ksz"]),
    # unknown options, before and after the required ones
    ("simulate_unknown", ["simulate", "--out", "{d}/o", "--bogus"], ["--bogus"]),
    ("ilc_unknown", ["ilc", "--bogus", "1", "--maps", "{d}", "--out", "{d}/o"], ["--bogus"]),
    ("sources_unknown", ["sources", "--maps", "{d}", "--out", "{d}/o", "--bogus"], ["--bogus"]),
    ("measure_unknown", ["measure", "--maps", "{d}", "--out", "{d}/o", "--bogus"], ["--bogus"]),
    ("templates_ksz_unknown", ["templates", "ksz", "--out", "{d}/x.npz", "--bogus"], ["--bogus"]),
    ("templates_fiducial_unknown", ["templates", "fiducial", "--out", "{d}/x.csv", "--bogus"], ["--bogus"]),
    ("templates_foreground_unknown", ["templates", "foreground", "--out", "{d}/x.npz", "--bogus"],
     ["--bogus"]),
    ("sample_unknown", ["sample", "--likelihood", "{d}/l.yaml", "--out", "{d}/o", "--steps", "3"],
     ["--steps"]),
    ("report_unknown", ["report", "--chains", "{d}", "--out", "{d}/r.md", "--bogus"], ["--bogus"]),
    ("forecast_unknown", ["forecast", "--experiment", "x", "--out", "{d}/o", "--bogus"], ["--bogus"]),
    ("bench_unknown", ["bench", "--bogus"], ["--bogus"]),
    ("demo_unknown", ["demo", "--out", "{d}/o", "--bogus"], ["--bogus"]),
    ("stray_positional", ["measure", "--out", "{d}/o", "extra_word"], ["extra_word"]),
    # bad numbers
    ("simulate_seed_word", ["simulate", "--out", "{d}/o", "--seed", "x"], ["--seed", "'x'"]),
    ("simulate_seed_float", ["simulate", "--out", "{d}/o", "--seed", "1.5"], ["--seed", "'1.5'"]),
    ("sample_seed_word", ["sample", "--likelihood", "{d}/l.yaml", "--out", "{d}/o", "--seed", "x"],
     ["--seed"]),
    ("sample_max_steps_word", ["sample", "--likelihood", "{d}/l.yaml", "--out", "{d}/o", "--max-steps",
                               "many"], ["--max-steps", "'many'"]),
    ("forecast_lmax_word", ["forecast", "--experiment", "x", "--out", "{d}/o", "--lmax", "x"], ["--lmax"]),
    ("forecast_lmax_float", ["forecast", "--experiment", "x", "--out", "{d}/o", "--lmax", "4000.5"],
     ["--lmax"]),
    ("bench_grid_word", ["bench", "--grid", "big"], ["--grid", "'big'"]),
    ("bench_res_word", ["bench", "--res", "fine"], ["--res"]),
    ("bench_splits_float", ["bench", "--splits", "4.5"], ["--splits"]),
    ("bench_repeats_word", ["bench", "--repeats", "x"], ["--repeats"]),
    ("demo_seed_word", ["demo", "--out", "{d}/o", "--seed", "x"], ["--seed"]),
    ("demo_injection_word", ["demo", "--out", "{d}/o", "--injection", "lots"], ["--injection"]),
]

# ---------------------------------------------------------------- values checked before any work
VALUES = [
    ("simulate_seed_negative", ["simulate", "--out", "{d}/o", "--seed", "-1"], ["--seed"]),
    ("sample_max_steps_zero", ["sample", "--likelihood", "{d}/valid_likelihood.yaml", "--out", "{d}/o",
                               "--max-steps", "0"], ["--max-steps"]),
    ("demo_injection_negative", ["demo", "--out", "{d}/o", "--injection", "-1"], ["--injection"]),
    ("forecast_lmax_below_lmin", ["forecast", "--experiment", "act_dr6_like", "--out", "{d}/o",
                                  "--lmax", "-1"], ["--lmax -1"]),
    ("forecast_unknown_preset", ["forecast", "--experiment", "nosuch_preset", "--out", "{d}/o"],
     ["nosuch_preset"]),
    ("forecast_missing_nongaussian_cov", ["forecast", "--experiment", "act_dr6_like", "--out", "{d}/o",
                                          "--nongaussian-cov", "{d}/nowhere.npy"], ["nowhere.npy"]),
    ("measure_list_and_prune", ["measure", "--out", "{d}/o", "--list-cache", "--prune-cache"],
     ["--list-cache", "--prune-cache"]),
    ("templates_ksz_out_not_npz", ["templates", "ksz", "--out", "{d}/grid.csv"], ["--out", "grid.csv"]),
    ("templates_foreground_out_not_npz", ["templates", "foreground", "--out", "{d}/fg.txt"],
     ["--out", "fg.txt"]),
    ("sources_missing_maps", ["sources", "--maps", "{d}/nowhere", "--out", "{d}/o"], ["nowhere"]),
    ("ilc_missing_maps", ["ilc", "--maps", "{d}/nowhere", "--out", "{d}/o"], ["nowhere"]),
    ("report_missing_chains", ["report", "--chains", "{d}/nowhere", "--out", "{d}/r.md"], ["nowhere"]),
    ("sample_missing_likelihood", ["sample", "--likelihood", "{d}/nowhere.yaml", "--out", "{d}/o"],
     ["nowhere.yaml"]),
]


@pytest.mark.parametrize("case", USAGE + VALUES, ids=[c[0] for c in USAGE + VALUES])
def test_usage_and_value_errors(d, case):
    id_, argv, names = case
    assert_one_line_exit_2(_probe(d, id_, argv, names))


# ---------------------------------------------------------------- bad configs
CONFIG_CASES = [(cmd, case) for cmd in CONFIG_COMMANDS for case in (*BAD_KEYS[cmd], *BAD_FILES)]


@pytest.mark.parametrize("cmd, case", CONFIG_CASES, ids=[f"{c}_{k}" for c, k in CONFIG_CASES])
def test_bad_config(d, cmd, case):
    before, option, after = CONFIG_COMMANDS[cmd]
    if case in BAD_FILES:
        path, names = d / BAD_FILES[case], [BAD_FILES[case]]
    else:
        path, names = d / f"{cmd}_{case}.yaml", [BAD_KEYS[cmd][case][1]]
        if case in ("inf", "nan"):
            names.append("finite")
    out = d / "out.npz" if cmd.startswith("templates_ksz") or cmd == "templates_foreground" else d / "out"
    argv = [*before, option, str(path), "--out", str(out), *after]
    assert_one_line_exit_2(_probe(d, f"{cmd}_{case}", argv, names))


# ---------------------------------------------------------------- unusable --out
OUT_CASES = ([(cmd, "under_a_file") for cmd in WRITERS] + [(cmd, "proc") for cmd in WRITERS]
             + [(cmd, "other_kind") for cmd in WRITERS] + [(cmd, "empty") for cmd in ("simulate", "report")])


@pytest.mark.parametrize("cmd, case", OUT_CASES, ids=[f"{c}_{k}" for c, k in OUT_CASES])
def test_unusable_out(d, cmd, case):
    argv, kind, suffix = WRITERS[cmd]
    if case == "under_a_file":
        out, names = f"{d}/a_file/out{suffix}", ["a_file", "not a folder"]
    elif case == "proc":
        out, names = f"{PROC}/out{suffix}", ["/proc", "pseudo file system"]
    elif case == "empty":
        out, names = "", ["--out is empty"]
    elif kind == "file":  # an existing folder where a file is to be written
        out, names = f"{d}/a_dir", ["a_dir", "is a folder"]
    else:  # an existing file where a folder is to be written
        out, names = f"{d}/a_file", ["a_file", "not a folder"]
    assert_one_line_exit_2(Probe(f"{cmd}_{case}", _fill(argv, d, out), tuple(names), watch=(str(d),)))


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere (the /proc probes cover it)")
@pytest.mark.parametrize("cmd", list(WRITERS))
def test_unwritable_out(d, tmp_path, cmd):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        argv, _, suffix = WRITERS[cmd]
        assert_one_line_exit_2(Probe(f"{cmd}_unwritable", _fill(argv, d, f"{ro}/out{suffix}"),
                                     ("Permission denied", str(ro)), watch=(str(tmp_path), str(d))))
    finally:
        ro.chmod(0o700)


# ---------------------------------------------------------------- a busy output
@pytest.mark.parametrize("cmd", LOCKED)
def test_output_in_use(d, cmd):
    """The test holds the lock (a live process on this host): every locking command refuses
    at once, naming the output and the holder, and leaves the output and the lock alone."""
    argv, _, suffix = WRITERS[cmd]
    full = _fill(argv, d, f"{d}/busy_{cmd}{suffix}")
    out = full[full.index("--out") + 1]
    with output_lock(out, "the test") as lock:
        held = lock.path.read_text()
        assert_one_line_exit_2(Probe(f"{cmd}_busy", full, (out, f"pid {os.getpid()}", socket.gethostname()),
                                     watch=(str(d),)))
        assert lock.path.read_text() == held
    assert not lock.path.exists() and not os.path.exists(out)


def test_the_suite_is_large_enough():
    n = len(USAGE) + len(VALUES) + len(CONFIG_CASES) + len(OUT_CASES) + len(LOCKED)
    assert n >= 80, n
