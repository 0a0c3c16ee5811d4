"""Default chunking of sweeps: same-shape pinv runs grouped into batched tasks, every other
run alone; a failing run in a batched chunk costs only its own row."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.interfaces.cli import main
from capswarm_qp.study import chunks, expand, load_sweep, read_rows, runner
from capswarm_qp.study.chunks import MAX_AUTO_CHUNK, auto_chunk_size, plan_chunks
from capswarm_qp.study.runner import run_chunk, run_one
from capswarm_qp.study.sweepfile import Plan

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_3B = ROOT / "scenarios" / "example_3b.toml"
#: 8 speeds x 2 shadow settings x 2 backends = 32 runs of 0.3 s: two pinv shapes.
SWEEP = f"""
name = "chunks"
scenario = "{EXAMPLE_3B}"
[run]
duration = 0.3
[[axes]]
key = "units[0,1].max_speed"
values = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0]
[[axes]]
key = "shadows.enabled"
values = [true, false]
[[axes]]
key = "backend"
values = ["pinv", "qp"]
"""


@pytest.fixture(scope="module")
def plan(tmp_path_factory: pytest.TempPathFactory) -> Plan:
    path = tmp_path_factory.mktemp("chunks") / "chunks.toml"
    path.write_text(SWEEP)
    return expand(load_sweep(path))


def test_auto_chunk_size_aims_at_four_tasks_per_worker() -> None:
    assert auto_chunk_size(40, 2) == 5  # 8 tasks of 5
    assert auto_chunk_size(41, 2) == 6
    assert auto_chunk_size(7, 2) == 1  # fewer runs than 4 tasks per worker: one each
    assert auto_chunk_size(100_000, 2) == MAX_AUTO_CHUNK
    assert auto_chunk_size(10, 0) == 3  # no worker yet: as one


def test_default_groups_same_shape_runs_of_one_backend(plan: Plan) -> None:
    tasks = plan_chunks(plan.runs, threads=1)
    assert sorted(s.key for t in tasks for s in t) == sorted(s.key for s in plan.runs)
    for backend in ("pinv", "qp"):  # qp with its defaults batches too (strict dual-newton)
        mine = [t for t in tasks if t[0].backend == backend]
        # 8 runs per shadow setting: 4 tasks of 2 each (8 / (4 x 1 thread))
        assert sorted(len(t) for t in mine) == [2] * 8
        for t in mine:  # one shape per task: one backend, one shadow setting
            assert {s.backend for s in t} == {backend}
            assert len({s.params["shadows.enabled"] for s in t}) == 1
    assert [t[0].index for t in tasks] == sorted(t[0].index for t in tasks)
    # explicit sizes keep their meaning; a custom simulate_fn cannot batch
    assert all(len(t) == 1 for t in plan_chunks(plan.runs, 1, chunk_size=1))
    assert [len(t) for t in plan_chunks(plan.runs, 1, chunk_size=10)] == [10, 10, 10, 2]
    assert all(len(t) == 1 for t in plan_chunks(plan.runs, 1, batchable=False))


def test_a_run_that_cannot_load_is_a_task_of_its_own(plan: Plan) -> None:
    pinv = [s for s in plan.runs if s.backend == "pinv"]
    broken = dataclasses.replace(pinv[0], document={**pinv[0].document, "units": []})
    assert chunks.batch_group_of(broken) is None
    tasks = plan_chunks([broken, *pinv[1:]], threads=1)
    assert [broken] in tasks


def test_a_failing_run_in_a_batched_chunk_costs_only_its_row(
        plan: Plan, monkeypatch: pytest.MonkeyPatch) -> None:
    group = [s for s in plan.runs if s.backend == "pinv" and s.params["shadows.enabled"]]
    victim = group[2].params["units[0,1].max_speed"]
    real = runner.run_metrics

    def failing(result: Any, sc: Any) -> Any:
        if sc.max_speed[0] == victim:
            raise RuntimeError("injected metrics failure")
        return real(result, sc)

    monkeypatch.setattr(runner, "run_metrics", failing)
    outs = run_chunk(group)  # the batch raises: every spec is rerun alone
    assert [o.row["run_key"] for o in outs] == [s.key for s in group]
    status = [o.row["status"] for o in outs]
    assert status == ["ok", "ok", "error"] + ["ok"] * (len(group) - 3)
    assert outs[2].row["error"].startswith("RuntimeError: injected metrics failure")
    monkeypatch.setattr(runner, "run_metrics", real)
    for spec, o in zip(group, outs, strict=True):
        if spec is not group[2]:  # each row is the run's own, computed alone
            alone = run_one(spec).row
            assert o.row["final_error"] == alone["final_error"]
            assert o.row["min_unit_distance"] == alone["min_unit_distance"]


def test_a_default_sweep_steps_each_chunk_as_one_batch(plan: Plan, tmp_path: Path) -> None:
    pinv = [s for s in plan.runs if s.backend == "pinv"]
    sub = dataclasses.replace(plan, runs=pinv)
    summary = cq.sweep(sub, tmp_path, workers=2, progress=False)
    rows = read_rows(tmp_path).to_pylist()
    assert (summary.ran, summary.errors) == (16, 0)
    assert [r["run_key"] for r in rows] == [s.key for s in pinv]
    # 8 runs per shape on 2 workers: one run per task (8 / (4 x 2)); the rows of a batch
    # share their start, so each task here started once per run
    assert len({(r["pid"], r["started_at"]) for r in rows}) == 16
    grouped = tmp_path / "grouped"
    cq.sweep(sub, grouped, workers=1, progress=False)  # 8 / 4: tasks of 2 runs
    batched = read_rows(grouped).to_pylist()
    assert len({r["started_at"] for r in batched}) == 8
    for a, b in zip(rows, batched, strict=True):  # batched rows equal single runs
        np.testing.assert_allclose(b["final_error"], a["final_error"], rtol=0, atol=1e-12)
        assert abs(b["min_unit_distance"] - a["min_unit_distance"]) <= 1e-12


def test_cli_chunk_size_takes_auto_or_a_positive_integer(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SWEEP)
    for bad in ("0", "x"):
        with pytest.raises(SystemExit) as exc:
            main(["sweep", str(path), "--chunk-size", bad, "--dry-run"])
        assert exc.value.code == 2
        assert "expected an integer >= 1 or auto" in capsys.readouterr().err
    assert main(["sweep", str(path), "--chunk-size", "auto", "--dry-run"]) == 0
