"""Bad-input probes of ``ksztri sample``, ``ksztri report`` and ``ksztri forecast`` (issue 19).

Each probe runs the command in-process on a tiny input with one thing wrong and asserts
the contract of ``tests/probes.py``: exit code 2, exactly one stderr line ``ksztri <cmd>:
error: …`` naming the offending file or key, nothing written (``docs/conventions.md``,
"Bad input"). The inputs are built once per module: small measurement, table and grid
files for ``sample``; one short ``ksztri sample`` run whose chain folder each ``report``
probe copies and damages; experiment files and matrices for ``forecast``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from inference_helpers import EDGES8, L8, corr_cov, synthetic_grid, tiny_amplitude_run
from probes import Probe, assert_one_line_exit_2

from ksztri_infer.cli import main

T8 = (L8 / 100) ** -0.7
C8 = corr_cov(0.3 * T8)


# ----------------------------------------------------------------------------- sample
def _measurement() -> dict:
    return {"L_centers": L8.tolist(), "L_edges": EDGES8.tolist(), "clkk": T8.tolist(),
            "cov": C8.tolist(), "n_sims": 100}


def _likelihood(measurement="m.json", table="t.txt") -> dict:
    return {"measurement": measurement,
            "components": [{"name": "ksz", "template": {"table": table}, "amplitude": "A_kSZ"}],
            "params": {"A_kSZ": {"uniform": [0, 5]}},
            "sampler": {"walkers": 8, "max_steps": 40, "check_every": 20}}


def _sample_case(d: Path, names, meas=None, cfg=None, text=None, extra_argv=()) -> Probe:
    """Folder ``d`` with a measurement (``meas`` mapping, or ``text`` written verbatim to
    m.json), the table t.txt, the grid g.npz and the likelihood l.yaml (``cfg``)."""
    d.mkdir(parents=True)
    if isinstance(text, bytes):
        (d / "m.json").write_bytes(text)
    elif text is not None:
        (d / "m.json").write_text(text)
    else:
        (d / "m.json").write_text(json.dumps(_measurement() if meas is None else meas))
    np.savetxt(d / "t.txt", np.column_stack([L8, T8]), header="L clkk")
    synthetic_grid(d / "g.npz")
    (d / "l.yaml").write_text(yaml.safe_dump(_likelihood() if cfg is None else cfg, sort_keys=False))
    argv = ("sample", "--likelihood", d / "l.yaml", "--out", d / "out", "--quiet", *extra_argv)
    return Probe(d.name, argv, tuple(names), watch=(d,))


def _renamed(probe: Probe, src: Path, dst: Path) -> Probe:
    src.rename(dst)
    return probe


def _meas(**change):
    m = _measurement()
    for k, v in change.items():
        if v is KeyError:
            del m[k]
        else:
            m[k] = v
    return m


def _cov_with(i, j, v):
    c = C8.tolist()
    c[i][j] = v
    return c


def _not_pd():
    ev, V = np.linalg.eigh(C8)
    ev[0] = -abs(ev[0])
    return (V @ np.diag(ev) @ V.T).tolist()


def _lik(**change):
    cfg = _likelihood()
    for k, v in change.items():
        cfg[k] = v
    return cfg


def _sampler(**change):
    return _lik(sampler={**_likelihood()["sampler"], **change})


def _prior(spec):
    return _lik(params={"A_kSZ": spec})


def _npz_measurement(d: Path, truncate=False, flip=False, **arrays):
    """Probe with m.npz as the measurement (optionally truncated or with bytes flipped)."""
    p = _sample_case(d, ["m.npz"], cfg=_likelihood(measurement="m.npz"))
    a = {"L_centers": L8, "clkk": T8, "cov": C8, "n_sims": np.array(100), **arrays}
    np.savez(d / "m.npz", **a)
    raw = bytearray((d / "m.npz").read_bytes())
    if truncate:
        raw = raw[: len(raw) // 2]
    if flip:
        for i in range(len(raw) // 3, len(raw) // 3 + 16):
            raw[i] ^= 0xFF
    (d / "m.npz").write_bytes(bytes(raw))
    return p


def _table(d: Path, names, content: bytes, suffix=".txt"):
    p = _sample_case(d, names, cfg=_likelihood(table=f"tt{suffix}"))
    (d / f"tt{suffix}").write_bytes(content)
    return p


def _grid_lik(grid="g.npz", **params):
    return _lik(components=[{"name": "ksz", "template": {"grid": grid}, "amplitude": "A_kSZ"}],
                params={"A_kSZ": {"uniform": [0, 5]}, "z_mid": {"uniform": [6, 10]},
                        "dz": {"uniform": [0.6, 5]}, **params})


def _grid(d: Path, names, mutate):
    p = _sample_case(d, names, cfg=_grid_lik())
    mutate(d / "g.npz")
    return p


def _grid_without(path: Path, key: str):
    with np.load(path) as z:
        a = {k: z[k] for k in z.files if k != key}
    np.savez(path, **a)


def _grid_negative(path: Path):
    with np.load(path) as z:
        a = {k: z[k] for k in z.files}
    a["clkk_reion"] = -a["clkk_reion"]
    np.savez(path, **a)


def _truncate(path: Path):
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])


def _chain_h5_truncated(d: Path):
    p = _sample_case(d, ["chain.h5"])
    (d / "out").mkdir()
    (d / "out" / "chain.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(200))
    return p


SAMPLE = {
    # the measurement file
    "meas_missing": lambda d: _sample_case(d, ["nowhere.json"], cfg=_likelihood("nowhere.json")),
    "meas_not_json": lambda d: _sample_case(d, ["m.json", "JSON"], text='{"clkk": [1, 2'),
    "meas_json_list": lambda d: _sample_case(d, ["m.json", "object"], text="[1, 2, 3]"),
    "meas_binary": lambda d: _sample_case(d, ["m.json"], text=bytes(range(128, 256))),
    "meas_wrong_suffix": lambda d: _renamed(
        _sample_case(d, ["m.txt", ".json or .npz"], cfg=_likelihood("m.txt")), d / "m.json", d / "m.txt"),
    "meas_no_clkk": lambda d: _sample_case(d, ["m.json", "clkk"], _meas(clkk=KeyError)),
    "meas_no_cov": lambda d: _sample_case(d, ["m.json", "cov"], _meas(cov=KeyError)),
    "meas_no_L": lambda d: _sample_case(d, ["m.json", "L_centers"], _meas(L_centers=KeyError,
                                                                          L_edges=KeyError)),
    "meas_clkk_string": lambda d: _sample_case(d, ["m.json", "clkk"], _meas(clkk=["x"] * 8)),
    "meas_clkk_text": lambda d: _sample_case(d, ["m.json", "clkk"], _meas(clkk="1 2 3")),
    "meas_clkk_2d": lambda d: _sample_case(d, ["m.json", "clkk"], _meas(clkk=[T8.tolist()])),
    "meas_cov_string": lambda d: _sample_case(d, ["m.json", "cov"], _meas(cov=_cov_with(0, 0, "x"))),
    "meas_cov_ragged": lambda d: _sample_case(d, ["m.json", "cov"], _meas(cov=C8.tolist()[:-1] + [[1.0]])),
    "meas_cov_1d": lambda d: _sample_case(d, ["m.json", "cov"], _meas(cov=np.diag(C8).tolist())),
    "meas_cov_shape": lambda d: _sample_case(d, ["m.json", "cov"], _meas(cov=C8[:7, :7].tolist())),
    "meas_L_length": lambda d: _sample_case(d, ["m.json", "L_centers"], _meas(L_centers=L8[:7].tolist())),
    "meas_L_decreasing": lambda d: _sample_case(d, ["m.json", "L_centers"],
                                                _meas(L_centers=L8[::-1].tolist(), L_edges=KeyError)),
    "meas_edges_length": lambda d: _sample_case(d, ["m.json", "L_edges"],
                                                _meas(L_edges=EDGES8[:-1].tolist())),
    "meas_clkk_nan": lambda d: _sample_case(d, ["m.json", "clkk", "non-finite"],
                                            _meas(clkk=[float("nan")] + T8[1:].tolist())),
    "meas_clkk_null": lambda d: _sample_case(d, ["m.json", "clkk"], _meas(clkk=[None] + T8[1:].tolist())),
    "meas_cov_nan": lambda d: _sample_case(d, ["m.json", "cov", "non-finite"],
                                           _meas(cov=_cov_with(2, 2, float("nan")))),
    "meas_cov_inf": lambda d: _sample_case(d, ["m.json", "cov"], _meas(cov=_cov_with(1, 1, float("inf")))),
    "meas_cov_not_pd": lambda d: _sample_case(d, ["m.json", "cov", "positive definite"],
                                              _meas(cov=_not_pd())),
    "meas_cov_asymmetric": lambda d: _sample_case(d, ["m.json", "cov", "symmetric"],
                                                  _meas(cov=_cov_with(0, 1, 2 * C8[0, 1]))),
    "meas_nsims_list": lambda d: _sample_case(d, ["m.json", "n_sims"], _meas(n_sims=[40])),
    "meas_nsims_string": lambda d: _sample_case(d, ["m.json", "n_sims"], _meas(n_sims="40")),
    "meas_nsims_zero": lambda d: _sample_case(d, ["m.json", "n_sims"], _meas(n_sims=0)),
    "meas_nsims_fraction": lambda d: _sample_case(d, ["m.json", "n_sims"], _meas(n_sims=40.5)),
    "meas_nsims_bool": lambda d: _sample_case(d, ["m.json", "n_sims"], _meas(n_sims=True)),
    "meas_nsims_too_few": lambda d: _sample_case(d, ["n_sims"], _meas(n_sims=10)),
    "meas_convention_list": lambda d: _sample_case(d, ["m.json", "convention"], _meas(convention=["unit"])),
    "meas_clkk_1e300": lambda d: _sample_case(d, ["m.json", "clkk", "bin"], _meas(clkk=[1e300] * 8)),
    "meas_npz_truncated": lambda d: _npz_measurement(d, truncate=True),
    "meas_npz_bitflip": lambda d: _npz_measurement(d, flip=True),
    "meas_npz_nsims_array": lambda d: _npz_measurement(d, n_sims=np.array([40])),
    "meas_npz_cov_nan": lambda d: _npz_measurement(d, cov=np.where(np.eye(8) > 0, np.nan, C8)),
    "meas_npz_strings": lambda d: _npz_measurement(d, clkk=np.array(["a"] * 8)),
    "meas_L_cut_empty": lambda d: _sample_case(d, ["L cut"], cfg=_lik(L_min=5000.0)),
    # templates
    "table_missing": lambda d: _sample_case(d, ["nowhere.txt"], cfg=_likelihood(table="nowhere.txt")),
    "table_truncated": lambda d: _table(d, ["tt.txt"], b"# L clkk\n30 1.0\n55 0.8\n85"),
    "table_binary": lambda d: _table(d, ["tt.txt"], bytes(range(128, 256))),
    "table_words": lambda d: _table(d, ["tt.txt"], b"30 x\n55 y\n"),
    "table_empty": lambda d: _table(d, ["tt.txt"], b"# nothing\n"),
    "table_nan": lambda d: _table(d, ["tt.txt"], "".join(f"{a} {'nan' if i == 3 else b}\n" for i, (a, b)
                                                         in enumerate(zip(L8, T8, strict=True))).encode()),
    "table_not_covering": lambda d: _table(d, ["tt.txt", "cover"], "".join(
        f"{a} {b}\n" for a, b in zip(L8[1:-1], T8[1:-1], strict=True)).encode()),
    "table_npz_truncated": lambda d: _table(d, ["tt.npz"], b"PK\x03\x04" + bytes(40), suffix=".npz"),
    "grid_missing": lambda d: _sample_case(d, ["nowhere.npz"], cfg=_grid_lik("nowhere.npz")),
    "grid_truncated": lambda d: _grid(d, ["g.npz"], _truncate),
    "grid_not_npz": lambda d: _grid(d, ["g.npz"], lambda p: p.write_text("z_mid dz\n1 2\n")),
    "grid_no_component": lambda d: _grid(d, ["g.npz", "clkk_reion"],
                                         lambda p: _grid_without(p, "clkk_reion")),
    "grid_negative": lambda d: _grid(d, ["g.npz"], _grid_negative),
    "grid_prior_outside": lambda d: _sample_case(d, ["z_mid"], cfg=_grid_lik(z_mid={"uniform": [20, 30]})),
    # params
    "prior_unknown_kind": lambda d: _sample_case(d, ["params.A_kSZ", "flat"], cfg=_prior({"flat": [0, 1]})),
    "prior_lower_gt_upper": lambda d: _sample_case(d, ["params.A_kSZ", "lower < upper"],
                                                   cfg=_prior({"uniform": [5, 1]})),
    # (the config layer may refuse a non-finite number anywhere in params first: "params" and the value)
    "prior_inf": lambda d: _sample_case(d, ["params", "inf"], cfg=_prior({"uniform": [0, float("inf")]})),
    "prior_nan": lambda d: _sample_case(d, ["params", "nan"], cfg=_prior({"uniform": [float("nan"), 1]})),
    "prior_gauss_sigma": lambda d: _sample_case(d, ["params.A_kSZ"], cfg=_prior({"gauss": [1, -1]})),
    "prior_loguniform_zero": lambda d: _sample_case(d, ["params.A_kSZ"], cfg=_prior({"loguniform": [0, 1]})),
    "prior_string": lambda d: _sample_case(d, ["params.A_kSZ"], cfg=_prior("x")),
    "prior_one_number": lambda d: _sample_case(d, ["params.A_kSZ"], cfg=_prior({"uniform": [1]})),
    "param_unused": lambda d: _sample_case(d, ["z_mid"], cfg=_lik(params={"A_kSZ": {"uniform": [0, 5]},
                                                                          "z_mid": {"uniform": [6, 9]}})),
    "constraint_never": lambda d: _sample_case(d, ["constraint"], cfg=_lik(
        constraints=[{"linear": {"A_kSZ": 1.0}, "min": 7.0}])),
    "derived_unknown": lambda d: _sample_case(d, ["derived.B", "nope"], cfg=_lik(
        derived={"B": {"linear": {"nope": 1.0}}})),
    # the likelihood file and the sampler settings
    "lik_missing": lambda d: _bare(d, ("sample", "--likelihood", d / "nowhere.yaml", "--out", d / "out"),
                                   ["nowhere.yaml"]),
    "lik_not_yaml": lambda d: _yaml_text(d, "measurement: [m.json\n"),
    "lik_list": lambda d: _yaml_text(d, "- measurement\n"),
    "lik_no_components": lambda d: _sample_case(d, ["components"], cfg=_lik(components=[])),
    "lik_component_no_template": lambda d: _sample_case(d, ["components[0]"], cfg=_lik(
        components=[{"name": "ksz", "template": {}, "amplitude": "A_kSZ"}])),
    "lik_correction": lambda d: _sample_case(d, ["covariance.correction"], cfg=_lik(
        covariance={"correction": "wishart"})),
    "lik_nsims_list": lambda d: _sample_case(d, ["covariance.n_sims"], cfg=_lik(covariance={"n_sims": [40]})),
    "sampler_unknown_key": lambda d: _sample_case(d, ["sampler.steps"], cfg=_sampler(steps=10)),
    "sampler_walkers_few": lambda d: _sample_case(d, ["sampler.walkers"], cfg=_sampler(walkers=2)),
    "sampler_walkers_text": lambda d: _sample_case(d, ["sampler.walkers"], cfg=_sampler(walkers="many")),
    "sampler_seed_negative": lambda d: _sample_case(d, ["sampler.seed"], cfg=_sampler(seed=-1)),
    "sampler_seed_huge": lambda d: _sample_case(d, ["sampler.seed"], cfg=_sampler(seed=2**40)),
    "sampler_pool": lambda d: _sample_case(d, ["sampler.pool"], cfg=_sampler(pool="many")),
    "sampler_tau_factor": lambda d: _sample_case(d, ["sampler.tau_factor"], cfg=_sampler(tau_factor=0)),
    "sampler_max_steps_list": lambda d: _sample_case(d, ["sampler.max_steps"], cfg=_sampler(max_steps=[10])),
    "argv_max_steps_zero": lambda d: _sample_case(d, ["--max-steps"], extra_argv=("--max-steps", "0")),
    "argv_seed_negative": lambda d: _sample_case(d, ["sampler.seed"], extra_argv=("--seed", "-3")),
    "chain_h5_truncated": _chain_h5_truncated,
}


def _bare(d: Path, argv, names) -> Probe:
    """A probe of an empty folder ``d`` (the input it names does not exist)."""
    d.mkdir(parents=True)
    return Probe(d.name, tuple(argv), tuple(names), watch=(d,))


def _yaml_text(d: Path, text: str) -> Probe:
    p = _sample_case(d, ["l.yaml"])
    (d / "l.yaml").write_text(text)
    return p


# ----------------------------------------------------------------------------- report
def _report_case(d: Path, chains: Path, names, damage=None) -> Probe:
    """A copy of the module's chain folder in ``d/chains``, damaged by ``damage(folder)``."""
    d.mkdir(parents=True)
    shutil.copytree(chains, d / "chains")
    if damage is not None:
        damage(d / "chains")
    return Probe(d.name, ("report", "--chains", d / "chains", "--out", d / "r.md", "--quiet"),
                 tuple(names), watch=(d,))


def _edit(name, fn):
    def damage(folder: Path):
        p = folder / name
        p.write_text(fn(p.read_text()))
    return damage


def _delete(name):
    return lambda folder: (folder / name).unlink()


def _summary_without(key):
    def fn(text):
        s = json.loads(text)
        del s[key]
        return json.dumps(s)
    return fn


def _ranges_swap(text):
    name, lo, hi = text.split()[:3]
    return f"{name}\t{hi}\t{lo}\n"


def _txt_cell(value):
    def fn(text):
        lines = text.splitlines()
        cells = lines[5].split()
        cells[2] = value
        lines[5] = " ".join(cells)
        return "\n".join(lines) + "\n"
    return fn


def _txt_column_dropped(text):
    return "\n".join(" ".join(ln.split()[:-1]) for ln in text.splitlines()) + "\n"


REPORT = {
    "no_chains_folder": lambda d, c: _bare(d, ("report", "--chains", d / "nowhere", "--out", d / "r.md"),
                                           ["nowhere"]),
    "no_summary": lambda d, c: _report_case(d, c, ["summary.json"], _delete("summary.json")),
    "summary_not_json": lambda d, c: _report_case(d, c, ["summary.json"],
                                                  _edit("summary.json", lambda t: t[:40])),
    "summary_list": lambda d, c: _report_case(d, c, ["summary.json"], _edit("summary.json", lambda t: "[1]")),
    "summary_no_chi2": lambda d, c: _report_case(d, c, ["summary.json", "chi2"],
                                                 _edit("summary.json", _summary_without("chi2"))),
    "summary_bad_content": lambda d, c: _report_case(d, c, ["summary.json"], _edit(
        "summary.json", lambda t: json.dumps({**json.loads(t), "measurement": 3}))),
    "no_chain_txt": lambda d, c: _report_case(d, c, ["chain.txt"], _delete("chain.txt")),
    "chain_txt_truncated": lambda d, c: _report_case(d, c, ["chain.txt"], _edit(
        "chain.txt", lambda t: t[: len(t) // 2 + 7])),
    "chain_txt_empty": lambda d, c: _report_case(d, c, ["chain.txt"], _edit("chain.txt", lambda t: "")),
    "chain_txt_word": lambda d, c: _report_case(d, c, ["chain.txt"], _edit("chain.txt", _txt_cell("x"))),
    "chain_txt_nan": lambda d, c: _report_case(d, c, ["chain.txt", "A_kSZ"], _edit("chain.txt",
                                                                                    _txt_cell("nan"))),
    "chain_txt_columns": lambda d, c: _report_case(d, c, ["chain.txt", "columns"],
                                                   _edit("chain.txt", _txt_column_dropped)),
    "chain_txt_weights": lambda d, c: _report_case(d, c, ["chain.txt", "weight"], _edit(
        "chain.txt", lambda t: t.replace("1.0000000000e+00 ", "-1.0000000000e+00 ", 1))),
    "chain_txt_one_row": lambda d, c: _report_case(d, c, ["chain.txt"], _edit(
        "chain.txt", lambda t: t.splitlines()[0] + "\n")),
    "no_paramnames": lambda d, c: _report_case(d, c, ["chain.paramnames"], _delete("chain.paramnames")),
    "paramnames_empty": lambda d, c: _report_case(d, c, ["chain.paramnames"], _edit("chain.paramnames",
                                                                                    lambda t: "\n")),
    "paramnames_twice": lambda d, c: _report_case(d, c, ["chain.paramnames", "twice"], _edit(
        "chain.paramnames", lambda t: t + t)),
    "paramnames_bad_name": lambda d, c: _report_case(d, c, ["chain.paramnames"], _edit(
        "chain.paramnames", lambda t: "1a\tx\n")),
    "no_ranges": lambda d, c: _report_case(d, c, ["chain.ranges"], _delete("chain.ranges")),
    "ranges_lower_gt_upper": lambda d, c: _report_case(d, c, ["chain.ranges", "A_kSZ", "lower < upper"],
                                                       _edit("chain.ranges", _ranges_swap)),
    "ranges_word": lambda d, c: _report_case(d, c, ["chain.ranges", "A_kSZ"], _edit(
        "chain.ranges", lambda t: "A_kSZ\tx\t10.0\n")),
    "ranges_nan": lambda d, c: _report_case(d, c, ["chain.ranges", "A_kSZ"], _edit(
        "chain.ranges", lambda t: "A_kSZ\tnan\t10.0\n")),
    "ranges_unknown": lambda d, c: _report_case(d, c, ["chain.ranges", "B_x"], _edit(
        "chain.ranges", lambda t: t + "B_x\t0\t1\n")),
    "ranges_columns": lambda d, c: _report_case(d, c, ["chain.ranges"], _edit("chain.ranges",
                                                                              lambda t: "A_kSZ 0\n")),
    "ranges_other_run": lambda d, c: _report_case(d, c, ["chain.txt", "A_kSZ", "outside"], _edit(
        "chain.ranges", lambda t: "A_kSZ\t5.0\t10.0\n")),
}


# ----------------------------------------------------------------------------- forecast
def _forecast(d: Path, names, experiment=None, yaml_text=None, extra=(), matrix=None, matrix_file="ng.npy"):
    d.mkdir(parents=True)
    if yaml_text is not None:
        (d / "exp.yaml").write_text(yaml_text)
        experiment = d / "exp.yaml"
    argv = ["forecast", "--experiment", experiment or "so_baseline", "--out", d / "out", "--no-plot",
            "--quiet", *extra]
    if matrix is not None:
        if matrix_file.endswith(".npy"):
            np.save(d / matrix_file, matrix)
        else:
            (d / matrix_file).write_text(matrix)
        argv += ["--nongaussian-cov", d / matrix_file]
    return Probe(d.name, tuple(argv), tuple(names), watch=(d,))


def _exp(**keys) -> str:
    return yaml.safe_dump({"base": "so_baseline", **keys}, sort_keys=False)


_NB = 10  # L bins of the presets (DEFAULT_L_EDGES)
_CH = {"name": "c150", "freq_ghz": 150, "fwhm_arcmin": 1.4, "noise_uk_arcmin": 10.0}

FORECAST = {
    "unknown_preset": lambda d: _forecast(d, ["so_basline"], experiment="so_basline"),
    "file_missing": lambda d: _forecast(d, ["nowhere.yaml"], experiment=d / "nowhere.yaml"),
    "yaml_invalid": lambda d: _forecast(d, ["exp.yaml"], yaml_text="base: [so_baseline\n"),
    "yaml_list": lambda d: _forecast(d, ["exp.yaml"], yaml_text="- so_baseline\n"),
    "unknown_key": lambda d: _forecast(d, ["exp.yaml", "bogus_key"], yaml_text=_exp(bogus_key=1)),
    "unknown_base": lambda d: _forecast(d, ["base", "nope"], yaml_text=_exp(base="nope")),
    "no_instrument": lambda d: _forecast(d, ["base or channels"], yaml_text="f_sky: 0.1\n"),
    "noise_negative": lambda d: _forecast(d, ["noise_uk_arcmin"], yaml_text=yaml.safe_dump(
        {"f_sky": 0.1, "channels": [{**_CH, "noise_uk_arcmin": -3}]})),
    "channel_no_name": lambda d: _forecast(d, ["channels[0].name"], yaml_text=yaml.safe_dump(
        {"f_sky": 0.1, "channels": [{k: v for k, v in _CH.items() if k != "name"}]})),
    "channels_twice": lambda d: _forecast(d, ["channels", "duplicate"], yaml_text=yaml.safe_dump(
        {"f_sky": 0.1, "channels": [_CH, _CH]})),
    "channels_empty": lambda d: _forecast(d, ["channels"], yaml_text=yaml.safe_dump(
        {"f_sky": 0.1, "channels": []})),
    "channel_subset": lambda d: _forecast(d, ["channel_subset"], yaml_text=_exp(channel_subset=["f999"])),
    "no_f_sky": lambda d: _forecast(d, ["f_sky"], yaml_text=yaml.safe_dump({"channels": [_CH]})),
    "f_sky_big": lambda d: _forecast(d, ["f_sky"], yaml_text=_exp(f_sky=1.5)),
    "noise_scale_zero": lambda d: _forecast(d, ["noise_scale"], yaml_text=_exp(noise_scale=0)),
    "lmax_big": lambda d: _forecast(d, ["lmax"], yaml_text=_exp(lmax=20000)),
    "lmax_fraction": lambda d: _forecast(d, ["lmax"], yaml_text=_exp(lmax=4000.5)),
    "lmin_ge_lmax": lambda d: _forecast(d, ["lmin"], yaml_text=_exp(lmin=5000, lmax=4000)),
    "L_edges_decreasing": lambda d: _forecast(d, ["L_edges"], yaml_text=_exp(L_edges=[100, 50, 20])),
    "L_edges_beyond_lmin": lambda d: _forecast(d, ["L_edges"], yaml_text=_exp(L_edges=[20, 100, 3500])),
    "n_splits_cross": lambda d: _forecast(d, ["n_splits"], yaml_text=_exp(n_splits=2)),
    "ilc_unknown": lambda d: _forecast(d, ["ilc"], yaml_text=_exp(ilc="best")),
    "estimator_unknown": lambda d: _forecast(d, ["estimator"], yaml_text=_exp(estimator="x")),
    "fourier_mask": lambda d: _forecast(d, ["fourier_mask"], yaml_text=_exp(fourier_mask=[1, 2, 3])),
    "params_unknown": lambda d: _forecast(d, ["params", "nope"], yaml_text=_exp(params=["z_mid", "nope"])),
    "params_twice": lambda d: _forecast(d, ["params"], yaml_text=_exp(params=["z_mid", "z_mid"])),
    "priors_unknown": lambda d: _forecast(d, ["priors.A_x"], yaml_text=_exp(priors={"A_x": 0.1})),
    "priors_negative": lambda d: _forecast(d, ["priors.A_late"], yaml_text=_exp(priors={"A_late": -1})),
    "tau_sigma_negative": lambda d: _forecast(d, ["tau.sigma"], yaml_text=_exp(tau={"sigma": -0.1})),
    "grid_side_small": lambda d: _forecast(d, ["grid.side_deg"], yaml_text=_exp(grid={"side_deg": 0.1})),
    "grid_side_huge": lambda d: _forecast(d, ["grid.side_deg"], yaml_text=_exp(grid={"side_deg": 1000})),
    "argv_lmax_low": lambda d: _forecast(d, ["--lmax"], extra=("--lmax", "100")),
    "argv_lmax_high": lambda d: _forecast(d, ["--lmax"], extra=("--lmax", "30000")),
    "argv_compare_unknown": lambda d: _forecast(d, ["nope"], extra=("--compare", "nope")),
    "ng_missing": lambda d: _forecast(d, ["nowhere.npy"], extra=("--nongaussian-cov", d / "nowhere.npy")),
    "ng_shape": lambda d: _forecast(d, ["nongaussian"], matrix=np.eye(_NB + 1)),
    "ng_vector": lambda d: _forecast(d, ["nongaussian"], matrix=np.ones(_NB)),
    "ng_asymmetric": lambda d: _forecast(d, ["nongaussian"], matrix=np.triu(np.ones((_NB, _NB)))),
    "ng_nan": lambda d: _forecast(d, ["nongaussian"], matrix=np.where(np.eye(_NB) > 0, np.nan, 0.0)),
    "ng_inf": lambda d: _forecast(d, ["nongaussian"], matrix=np.where(np.eye(_NB) > 0, np.inf, 0.0)),
    "ng_negative_definite": lambda d: _forecast(d, ["nongaussian", "positive"], matrix=-np.eye(_NB)),
    "ng_indefinite": lambda d: _forecast(d, ["nongaussian", "positive"],
                                         matrix=np.diag([1.0] * (_NB - 1) + [-1.0])),
    "ng_json_no_cov": lambda d: _forecast(d, ["nongaussian"], matrix='{"matrix": []}', matrix_file="n.json"),
    "ng_json_broken": lambda d: _forecast(d, ["nongaussian"], matrix='{"cov": [[1, 2]', matrix_file="n.json"),
    "ng_json_words": lambda d: _forecast(d, ["nongaussian"], matrix='{"cov": [["a"]]}', matrix_file="n.json"),
    "singular_fisher": lambda d: _forecast(d, ["A_late", "not finite"], yaml_text=_exp(
        params=["A_kSZ", "A_late"], priors={"A_late": None}, contaminants={"late": False})),
}

CASES = [(cmd, k) for cmd, table in (("sample", SAMPLE), ("report", REPORT), ("forecast", FORECAST))
         for k in table]


@pytest.fixture(scope="module")
def chain_folder(tmp_path_factory) -> Path:
    """One short ``ksztri sample`` run (8 walkers, 200 steps, one parameter)."""
    d = tmp_path_factory.mktemp("chain")
    assert main(tiny_amplitude_run(d)) == 0
    return d / "run"


@pytest.fixture(scope="module")
def probes(tmp_path_factory, chain_folder) -> dict:
    root = tmp_path_factory.mktemp("probes")
    out = {}
    for cmd, table in (("sample", SAMPLE), ("report", REPORT), ("forecast", FORECAST)):
        for k, build in table.items():
            d = root / cmd / k
            out[(cmd, k)] = build(d, chain_folder) if cmd == "report" else build(d)
    return out


def test_enough_probes():
    assert len(CASES) >= 50


@pytest.mark.parametrize("cmd, case", CASES, ids=[f"{c}-{k}" for c, k in CASES])
def test_probe(probes, cmd, case):
    assert_one_line_exit_2(probes[(cmd, case)])
