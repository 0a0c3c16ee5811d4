"""Sweep files: parsing, expansion, validation before any run, the row store (no Dask)."""

from __future__ import annotations

import itertools
import signal
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.interfaces.cli import main
from capswarm_qp.study import expand, load_sweep
from capswarm_qp.study.runner import run_chunk
from capswarm_qp.study.store import SweepStore, row_schema

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_3B = ROOT / "scenarios" / "example_3b.toml"


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'scenario = "{EXAMPLE_3B}"\n' + text)
    return path


GRID = """
[run]
duration = 0.2
[[axes]]
key = "units[0,1].max_speed"
logspace = [0.02, 1.0, 3]
[[axes]]
key = "controller.K"
linspace = [0.1, 1.0, 2]
[[axes]]
key = "backend"
values = ["pinv", "qp"]
[[axes]]
key = "shadows.enabled"
values = [true, false]
"""


def test_grid_expands_to_the_product_in_axis_order(tmp_path: Path) -> None:
    plan = expand(load_sweep(write(tmp_path, GRID)))
    speeds, ks = np.geomspace(0.02, 1.0, 3), np.linspace(0.1, 1.0, 2)
    combos = list(itertools.product(speeds, ks, ["pinv", "qp"], [True, False]))
    assert len(plan.runs) == 24 and plan.duplicates == 0
    for spec, (v, k, b, s) in zip(plan.runs, combos, strict=True):
        assert spec.params["units[0,1].max_speed"] == v and spec.params["controller.K"] == k
        assert spec.backend == b and spec.params["shadows.enabled"] is s
        sc = cq.scenario_from_dict(spec.document)
        # the edit reaches units 0 and 1 only; unit 2 keeps the file's default of 1.0
        assert list(sc.max_speed) == [v, v, 1.0, 1.0]
        assert sc.controller.K == k and sc.shadows.enabled is s and spec.duration == 0.2
    assert len({s.key for s in plan.runs}) == 24
    assert [s.key for s in expand(load_sweep(write(tmp_path, GRID))).runs] == [
        s.key for s in plan.runs]  # keys are stable


def test_scaled_axis_zipped_group_random_samples_and_replicates(tmp_path: Path) -> None:
    path = tmp_path / "g.toml"
    path.write_text("""
replicates = 3
[scenario]
generate = { n_units = 5, n_objectives = 2, seed = 7 }
[[axes]]
key = "units[*].max_speed"
scale = true
values = [0.5, 2.0]
group = "z"
[[axes]]
key = "safety.d_safe"
values = [0.01, 0.02]
group = "z"
[[axes]]
key = "controller.K"
distribution = "loguniform"
low = 0.1
high = 1.0
count = 4
seed = 3
""")
    plan = expand(load_sweep(path))
    assert len(plan.runs) == 2 * 4 * 3
    base = cq.random_scenario(5, 2, seed=7)
    rng = np.random.default_rng(3)
    ks = np.exp(rng.uniform(np.log(0.1), np.log(1.0), 4))
    for spec in plan.runs:
        sc = cq.scenario_from_dict(spec.document)
        r = spec.replicate
        ref = cq.random_scenario(5, 2, seed=7 + r)  # replicates offset generate.seed
        f = spec.params["units[*].max_speed"]
        np.testing.assert_allclose(sc.max_speed, f * ref.max_speed, rtol=1e-15)
        assert spec.params["safety.d_safe"] == {0.5: 0.01, 2.0: 0.02}[f]  # zipped
        assert spec.params["controller.K"] in ks.tolist()
        if r == 0:
            np.testing.assert_array_equal(sc.initial_positions, base.initial_positions)
    assert not np.array_equal(cq.scenario_from_dict(plan.runs[1].document).initial_positions,
                              base.initial_positions)


#: Two axes whose product holds pinv runs with a qp-only option (kept once).
BACKEND_SOLVER = """
[[axes]]
key = "backend"
values = ["pinv", "qp"]
[[axes]]
key = "solver"
values = ["clarabel", "dual-newton"]
"""


def test_qp_options_on_pinv_runs_are_kept_once(tmp_path: Path) -> None:
    plan = expand(load_sweep(write(tmp_path, BACKEND_SOLVER)))
    assert [(s.backend, s.params["solver"]) for s in plan.runs] == [
        ("pinv", None), ("qp", "clarabel"), ("qp", "dual-newton")]
    assert plan.duplicates == 1


@pytest.mark.parametrize(("text", "expected"), [
    ('[[axes]]\nkey = "controller.KK"\nvalues = [1.0]\n',
     "axes[0] (controller.KK): controller.KK: unknown key"),
    ('[[axes]]\nkey = "contrller.K"\nvalues = [1.0]\n',
     "axes[0] (contrller.K): contrller.K: no contrller in the base scenario (expected one of: "),
    ('[[axes]]\nkey = "units[9].max_speed"\nvalues = [1.0]\n',
     "axes[0] (units[9].max_speed): units[9].max_speed: [9] selects no entry"),
    ('[[axes]]\nkey = "controller.K"\nvalues = []\n',
     "axes[0] (controller.K).values: the axis has no values"),
    ('[[axes]]\nkey = "controller.K"\nlinspace = [0.1, 1.0, 0]\n',
     "axes[0] (controller.K).linspace: the axis has no values"),
    ('[[axes]]\nkey = "controller.K"\nvalues = [0.2, -1.0]\n',
     "axes[0] (controller.K): controller.K: must be > 0, got -1"),
    ('[[axes]]\nkey = "units[*].max_speed"\nvalues = [0.0]\n',
     "axes[0] (units[*].max_speed): units[0].max_speed: must be > 0, got 0"),
    ('[[axes]]\nkey = "solver"\nvalues = ["nope"]\n[run]\nbackend = "qp"\n',
     "axes[0] (solver): "),
    ('[[axes]]\nkey = "generate.seed"\nvalues = [1]\n',
     "axes[0] (generate.seed): the base scenario has no [generate] table"),
    ('[[axes]]\nkey = "controller.K"\nvalues = [0.1]\nlinspace = [0.1, 1, 2]\n',
     "give exactly one of"),
    ('[run]\nsolverr = "x"\n', "run.solverr: unknown run option"),
])
def test_bad_sweep_files_give_one_line_and_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, expected: str) -> None:
    path = write(tmp_path, text)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"capswarm: error: {path}: ") and expected in err, err
    assert "\n" not in err and not out.exists()  # nothing started, nothing written


def test_unreachable_scheduler_exits_2_before_any_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "out"
    t0 = time.perf_counter()
    code = main(["sweep", str(write(tmp_path, GRID)), "--out", str(out), "--scheduler",
                 f"tcp://127.0.0.1:{port}", "--connect-timeout", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "cannot connect" in err[0], err
    assert not out.exists() and time.perf_counter() - t0 < 20


@pytest.mark.parametrize(("args", "key"), [
    (["--scheduler", "foo://x:1"], "--scheduler"),  # unknown scheme (was a traceback)
    (["--scheduler", "tcp://host-without-port"], "--scheduler"),
    (["--connect-timeout", "nan"], "--connect-timeout"),  # (was a KeyError traceback)
    (["--connect-timeout", "-1"], "--connect-timeout"),
    (["--workers", "100000"], "--workers"),  # (was minutes starting a cluster)
    (["--workers", "0"], "--workers"),
])
def test_sweep_arguments_are_checked_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
        key: str) -> None:
    out = tmp_path / "out"
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as stop:  # argparse: usage and one error line, exit 2
        main(["sweep", str(write(tmp_path, GRID)), "--out", str(out), *args])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and f"argument {key}: expected" in err
    assert "Traceback" not in err and not out.exists()
    assert time.perf_counter() - t0 < 1.0


def test_dry_run_lists_every_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = expand(load_sweep(write(tmp_path, GRID)))
    assert main(["sweep", str(write(tmp_path, GRID)), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "s: 24 runs" and len(lines) == 25
    assert [ln.split()[1] for ln in lines[1:]] == [s.key for s in plan.runs]


def test_store_keeps_one_row_per_key_and_ignores_partial_files(tmp_path: Path) -> None:
    plan = expand(load_sweep(write(tmp_path, GRID)))
    store = SweepStore(tmp_path / "out")
    store.prepare(plan)
    schema = row_schema(plan)
    outs = run_chunk(plan.runs[:3])
    rows = [o.row for o in outs]
    store.write_rows(rows[:2], schema)
    failed = dict(rows[0], status="error", error="RuntimeError: x", finished_at=time.time())
    store.write_rows([failed, rows[2]], schema)  # a later error of a run stored as ok
    (store.rows_dir / ".part-x.parquet.tmp").write_bytes(b"half a file")  # a killed writer
    merged = store.compact()
    assert merged is not None and store.parts() == [merged]
    store.write_rows([rows[1]], schema)  # as after a crash between merge and removal
    table = store.read()
    assert table.column("run_key").to_pylist() == [s.key for s in plan.runs[:3]]
    assert table.column("status").to_pylist() == ["ok"] * 3
    assert store.completed_keys() == {s.key for s in plan.runs[:3]}
    again = cq.simulate(cq.scenario_from_dict(plan.runs[0].document), "pinv", duration=0.2)
    err = np.abs(again.coverage[-1] - again.desired[-1])
    np.testing.assert_array_equal(table.column("final_error").to_pylist()[0], err)


# -- issue 24: names, run counts, [report], foreign row files, one-line errors ---------

SMALL = """
[run]
duration = 0.05
[[axes]]
key = "controller.K"
values = [0.5, 1.0]
"""


def stored(tmp_path: Path, text: str = SMALL) -> tuple[Path, Path]:
    """A results folder with the rows of a small sweep (run in-process, no Dask)."""
    path = write(tmp_path, text)
    plan = expand(load_sweep(path))
    out = tmp_path / "out"
    store = SweepStore(out)
    store.prepare(plan)
    store.write_rows([o.row for o in run_chunk(plan.runs)], row_schema(plan))
    return path, out


def no_cluster(*args: object, **kwargs: object) -> None:
    raise AssertionError("a cluster was started")


def files_under(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("name", [
    "../escaped", "sub/dir", "back\\\\slash", "..", ".", "", "line\\nbreak", "tab\\there",
    "nul\\u0000byte", " padded"])
def test_a_sweep_name_that_is_not_a_plain_folder_name_is_refused(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        name: str) -> None:
    path = write(tmp_path, f'name = "{name}"\n' + SMALL)
    monkeypatch.chdir(tmp_path)
    before = files_under(tmp_path)
    assert main(["sweep", str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"capswarm: error: {path}: name: ") and "\n" not in err, err
    assert "runs/<name>" in err or "white space" in err  # says what a name must be
    assert files_under(tmp_path) == before  # nothing written, inside runs/ or out of it


def test_an_absolute_sweep_name_is_refused_and_writes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "elsewhere"
    path = write(tmp_path, f'name = "{target}"\n' + SMALL)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("capswarm_qp.study.engine.connect", no_cluster)
    with pytest.raises(cq.study.SweepError) as info:
        load_sweep(path)
    assert info.value.key == "name" and "plain folder name without '/'" in str(info.value)
    assert main(["sweep", str(path)]) == 2
    assert not target.exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize(("axes", "replicates", "key", "count"), [
    ([("controller.K", 101), ("safety.d_safe", 100)], 1, "axes", "10,100 runs"),
    ([("controller.K", 200, "g"), ("safety.d_safe", 200, "g"), ("capability.M", 60)], 1,
     "axes", "group 'g' (axes[0] (controller.K), axes[1] (safety.d_safe)) 200 x "
             "axes[2] (capability.M) 60 = 12,000 runs"),
    ([("controller.K", 100), ("safety.d_safe", 50)], 3, "replicates",
     "replicates 3 = 15,000 runs"),
    ([], 10_001, "replicates", "replicates 10,001 = 10,001 runs"),
    ([("controller.K", 20_000)], 1, "axes[0] (controller.K).linspace",
     "20,000 values; an axis may have at most 10,000"),
    ([("controller.K", 10**15)], 1, "axes[0] (controller.K).linspace",
     "1,000,000,000,000,000 values"),
])
def test_the_run_count_is_bounded_before_any_run_is_built(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        axes: list[tuple[Any, ...]], replicates: int, key: str, count: str) -> None:
    from capswarm_qp.study import sweepfile

    def never(*args: object, **kwargs: object) -> None:
        raise AssertionError("a run was built")

    monkeypatch.setattr(sweepfile, "_run", never)
    text = f"replicates = {replicates}\n"
    for a in axes:
        text += f'[[axes]]\nkey = "{a[0]}"\nlinspace = [1.0, 2.0, {a[1]}]\n'
        text += f'group = "{a[2]}"\n' if len(a) > 2 else ""
    path = write(tmp_path, text)
    t0 = time.perf_counter()
    with pytest.raises(cq.study.SweepError) as info:
        expand(load_sweep(path))
    assert time.perf_counter() - t0 < 1.0
    assert info.value.key == key and count in str(info.value) and "MAX_RUNS" in str(info.value)
    t0 = time.perf_counter()
    assert main(["sweep", str(path), "--dry-run"]) == 2  # the CLI, before listing anything
    out, err = capsys.readouterr()
    assert time.perf_counter() - t0 < 1.0 and not out and len(err.splitlines()) == 1


def test_run_count_is_the_expansion_before_merging_and_the_bound_is_inclusive(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from capswarm_qp.study import axes, sweepfile

    text = "replicates = 2" + BACKEND_SOLVER + """[[axes]]
key = "controller.K"
values = [0.2, 0.4, 0.6]
group = "z"
[[axes]]
key = "safety.d_safe"
values = [0.01, 0.02, 0.03]
group = "z"
"""
    sweep = load_sweep(write(tmp_path, text))
    plan = expand(sweep)
    assert sweepfile.run_count(sweep) == 2 * 2 * 3 * 2 == len(plan.runs) + plan.duplicates
    monkeypatch.setattr(axes, "MAX_RUNS", 24)
    assert len(expand(load_sweep(write(tmp_path, text))).runs) == 18  # 24 runs: allowed
    monkeypatch.setattr(axes, "MAX_RUNS", 23)
    with pytest.raises(cq.study.SweepError, match="= 24 runs; a sweep may have at most 23"):
        load_sweep(write(tmp_path, text))


@pytest.mark.parametrize(("table", "expected"), [
    ('metrc = "settled"', "report.metrc: unknown key (expected one of: group, heatmap, "
                          "metric, x)"),
    ("metric = 3", "report.metric: expected a metric column (one of: "),
    ('metric = "settling"', "report.metric: expected a metric column"),
    ('x = ["controller.K"]', "report.x: expected the key of an axis other than the group "
                             "'backend' (one of: controller.K, shadows.enabled)"),
    ('x = "controller.KK"', "report.x: expected the key of an axis"),
    ('heatmap = "controller.K,shadows.enabled"', "report.heatmap: expected two different "
                                                 "axis keys"),
    ('heatmap = ["controller.K"]', "report.heatmap: expected two different axis keys"),
    ('heatmap = ["controller.K", "controller.K"]', "report.heatmap: expected two"),
    ("group = true", "report.group: expected the name of a parameter column (one of: "
                     "backend, duration, dt, solver, formulation, distance_constraints, "
                     "replicate, controller.K, shadows.enabled), got True"),
    ('group = "controller.K"\nx = "controller.K"', "report.x: expected the key of an axis "
                                                   "other than the group 'controller.K'"),
    ('group = "host"', "report.group: expected the name of a parameter column"),
])
def test_report_tables_are_checked_key_by_key(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], table: str, expected: str) -> None:
    path = write(tmp_path, SMALL + '[[axes]]\nkey = "shadows.enabled"\nvalues = [true]\n'
                 f"[report]\n{table}\n")
    assert main(["sweep", str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"capswarm: error: {path}: {expected}"), err
    assert "\n" not in err


def test_report_tables_that_name_what_exists_are_kept(tmp_path: Path) -> None:
    table = ('metric = "wall_time"\nx = "shadows.enabled"\ngroup = "controller.K"\n'
             'heatmap = ["shadows.enabled", "units[*].radius"]\n')
    sweep = load_sweep(write(tmp_path, SMALL + '[[axes]]\nkey = "shadows.enabled"\n'
                             'values = [true, false]\n[[axes]]\nkey = "units[*].radius"\n'
                             f'values = [0.1]\n[report]\n{table}'))
    assert sweep.report == {"metric": "wall_time", "x": "shadows.enabled",
                            "group": "controller.K",
                            "heatmap": ["shadows.enabled", "units[*].radius"]}
    for shipped in (ROOT / "sweeps").glob("*.toml"):
        assert load_sweep(shipped).report  # the shipped studies' tables pass


def test_a_manifest_report_table_of_the_wrong_types_is_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    _, out = stored(tmp_path)
    manifest = json.loads((out / "sweep.json").read_text())
    for bad in ({"group": "nope"}, {"heatmap": "controller.K"}, {"metric": 3}):
        (out / "sweep.json").write_text(json.dumps({**manifest, "report": bad}))
        assert main(["sweep-report", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"capswarm: error: {out / 'sweep.json'}: report.") and (
            "\n" not in err), err


def foreign_table(kind: str) -> Any:
    import pyarrow as pa

    if kind == "other columns":
        return pa.table({"x": [1, 2, 3]})
    if kind == "typed otherwise":
        return pa.table({"run_key": [1], "index": [0], "status": ["ok"], "error": ["-"],
                         "finished_at": [1.0]})
    return pa.table({"run_key": pa.array([None], pa.string()), "index": [0],
                     "status": ["ok"], "error": pa.array([None], pa.string()),
                     "finished_at": [1.0]})


@pytest.mark.parametrize(("name", "kind", "why"), [
    ("notes.parquet", "rows", "its name is not one the store writes"),
    ("part-1-2-3.parquet", "other columns", "no run_key column"),
    ("all-7.parquet", "typed otherwise", "column run_key is int64, expected a string"),
    ("part-4-5-6.parquet", "no key", "rows without a run_key"),
    ("part-7-8-9.parquet", "folder", "not a regular file"),
])
def test_a_foreign_parquet_file_in_rows_is_refused_and_kept(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        name: str, kind: str, why: str) -> None:
    import pyarrow.parquet as pq

    path, out = stored(tmp_path)
    store = SweepStore(out)
    foreign = store.rows_dir / name
    rows = store.read()
    if kind == "rows":  # a copy of real rows under a name the store does not write
        pq.write_table(rows, foreign)
    elif kind == "folder":  # a dataset folder, which pyarrow would read as rows
        foreign.mkdir()
        pq.write_table(rows, foreign / "rows.parquet")
    else:
        pq.write_table(foreign_table(kind), foreign)
    (store.rows_dir / "README.txt").write_text("mine")  # not *.parquet: left alone
    before = files_under(out)
    for call in (store.read, store.compact, store.completed_keys):
        with pytest.raises(cq.errors.ResultError) as info:
            call()
        assert str(info.value).startswith(f"{foreign}: not a row file of this sweep ({why}")
    monkeypatch.setattr("capswarm_qp.study.engine.connect", no_cluster)
    sweep = write(tmp_path, SMALL.replace("[0.5, 1.0]", "[0.5, 1.0, 2.0]"))  # one more run
    assert main(["sweep", str(sweep), "--out", str(out)]) == 2  # resume: before a cluster
    assert main(["sweep-report", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(f"capswarm: error: {foreign}: not a row file" in e
                                 for e in err), err
    assert files_under(out) == before  # nothing read into the rows, merged or removed


def test_prepare_removes_only_the_stores_own_temporary_files(tmp_path: Path) -> None:
    path, out = stored(tmp_path)
    rows = out / "rows"
    mine = [rows / ".notes.tmp", rows / ".part-x.parquet.tmp", rows / ".all-1.parquet.tmp"]
    for p in mine:
        p.write_text("user data")
    stale = rows / ".part-1-2-3.parquet.0123456789ab.tmp"  # as write_atomic names them
    stale.write_bytes(b"half a file")
    SweepStore(out).prepare(expand(load_sweep(path)))
    assert not stale.exists() and all(p.read_text() == "user data" for p in mine)


@pytest.mark.parametrize("where", ["file", "under a file", "rows is a file"])
def test_an_out_folder_that_is_a_file_is_one_line_before_any_cluster(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        where: str) -> None:
    monkeypatch.setattr("capswarm_qp.study.engine.connect", no_cluster)
    blocker = tmp_path / "results"
    if where == "rows is a file":
        blocker.mkdir()
        (blocker / "rows").write_text("mine")
        out, culprit = blocker, blocker / "rows"
    else:
        blocker.write_text("mine")
        out = blocker if where == "file" else blocker / "sub" / "dir"
        culprit = blocker
    t0 = time.perf_counter()
    assert main(["sweep", str(write(tmp_path, SMALL)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"capswarm: error: --out {out}: ") and "\n" not in err, err
    assert f"{culprit} exists and is not a folder" in err or (
        out == culprit and "exists and is not a folder" in err)
    assert time.perf_counter() - t0 < 1.0 and "mine" in (culprit.read_text())


@pytest.mark.parametrize("where", ["report is a file", "--out is a file",
                                   "summary.md is a folder"])
def test_a_report_folder_in_the_way_is_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], where: str) -> None:
    _, out = stored(tmp_path)
    args = ["sweep-report", str(out)]
    if where == "report is a file":
        (out / "report").write_text("mine")
        culprit = out / "report"
    elif where == "--out is a file":
        culprit = tmp_path / "figures"
        culprit.write_text("mine")
        args += ["--out", str(culprit)]
    else:
        (out / "report" / "summary.md").mkdir(parents=True)
        culprit = out / "report" / "summary.md"
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("capswarm: error: ") and str(culprit) in err and "\n" not in err, err


@pytest.mark.parametrize("key", ["controller.K\\n", "controller.K\\t", "\\ncontroller.K",
                                 " controller.K", "controller. K", "backend\\n",
                                 "units[0].max_speed\\r"])
def test_an_axis_key_with_control_characters_or_spaces_is_refused_at_load(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], key: str) -> None:
    path = write(tmp_path, f'[[axes]]\nkey = "{key}"\nvalues = [0.5]\n'
                           '[[axes]]\nkey = "controller.K"\nvalues = [0.7]\n')
    with pytest.raises(cq.study.SweepError) as info:
        load_sweep(path)
    assert info.value.key.startswith("axes[0]")
    assert main(["sweep", str(path), "--dry-run"]) == 2
    out, err = capsys.readouterr()
    assert not out and len(err.splitlines()) == 1 and f"{path}: axes[0]" in err, err


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129),
                                              (signal.SIGINT, 130)])
def test_a_stop_signal_during_a_sweep_exits_128_plus_its_number(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        signum: int, code: int) -> None:
    from capswarm_qp.interrupts import Interrupted

    def stopped(*args: object, **kwargs: object) -> None:
        raise Interrupted(signum)  # what signals_as_interrupts raises in the main thread

    monkeypatch.setattr("capswarm_qp.study.engine.connect", stopped)
    assert main(["sweep", str(write(tmp_path, SMALL)), "--out", str(tmp_path / "o")]) == code
    err = capsys.readouterr().err.strip()
    assert err == (f"capswarm: interrupted by {signal.Signals(signum).name}: 0 of 2 runs "
                   f"stored in {tmp_path / 'o'}; rerun the same command to resume")
