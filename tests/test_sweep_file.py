"""Sweep files: parsing, expansion, validation before any run, the row store (no Dask)."""

from __future__ import annotations

import itertools
import socket
import time
from pathlib import Path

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


def test_qp_options_on_pinv_runs_are_kept_once(tmp_path: Path) -> None:
    plan = expand(load_sweep(write(tmp_path, """
[[axes]]
key = "backend"
values = ["pinv", "qp"]
[[axes]]
key = "solver"
values = ["clarabel", "dual-newton"]
""")))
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
