"""Sweeps on Dask: an in-process LocalCluster, a real ``dask scheduler`` with two
``dask worker`` processes, a worker killed mid-sweep, resume, error rows, Ctrl-C, report."""

from __future__ import annotations

import collections
import functools
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

import capswarm_qp as cq
from capswarm_qp import testing
from capswarm_qp.interfaces.cli import main
from capswarm_qp.study import expand, load_sweep, read_rows
from capswarm_qp.study.metrics import TIMING
from capswarm_qp.study.report import write_report
from capswarm_qp.study.runner import run_chunk
from capswarm_qp.study.store import SweepStore, row_schema

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_3B = ROOT / "scenarios" / "example_3b.toml"
SWEEP = f"""
name = "acceptance"
scenario = "{EXAMPLE_3B}"
[run]
duration = 0.2
[[axes]]
key = "units[0,1].max_speed"
values = [0.1, 0.5, 1.0]
[[axes]]
key = "controller.K"
values = [0.2, 0.6]
[[axes]]
key = "backend"
values = ["pinv", "qp"]
[[axes]]
key = "shadows.enabled"
values = [true, false]
"""
#: Raises for K = 0.6 with the slow units at 0.1 m/s: 4 of the 24 runs.
FAILING = functools.partial(testing.simulate_failing, fail_K=0.6, fail_speed=0.1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def interruptible_group() -> None:
    """In the child: a process group of its own (its workers join it) and the default
    SIGINT disposition (a shell without job control starts children ignoring it)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    os.setsid()


def comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sweep") / "acceptance.toml"
    path.write_text(SWEEP)
    return path


@pytest.fixture(scope="module")
def local(sweep_file: Path, tmp_path_factory: pytest.TempPathFactory
          ) -> tuple[Path, Any, list[dict[str, Any]]]:
    """The sweep on an in-process LocalCluster of 2 workers, after 4 runs were stored by
    an earlier (in-process) call, as after an interruption."""
    out = tmp_path_factory.mktemp("local")
    plan = expand(load_sweep(sweep_file))
    store = SweepStore(out)
    store.prepare(plan)
    store.write_rows([o.row for o in run_chunk(plan.runs[:4], FAILING)], row_schema(plan))
    summary = cq.sweep(sweep_file, out, workers=2, simulate_fn=FAILING, progress=False)
    return out, summary, read_rows(out).to_pylist()


def test_local_cluster_stores_every_run_once(
        local: tuple[Path, Any, list[dict[str, Any]]], sweep_file: Path) -> None:
    out, summary, rows = local
    plan = expand(load_sweep(sweep_file))
    assert (summary.total, summary.skipped, summary.ran, summary.errors) == (24, 4, 20, 4)
    assert [r["run_key"] for r in rows] == [s.key for s in plan.runs]
    raw = pq.read_table(out / "rows").column("run_key").to_pylist()  # no dedupe
    assert sorted(raw) == sorted(s.key for s in plan.runs)
    assert len({r["worker"] for r in rows[4:]}) == 2  # both workers ran
    for spec, row in zip(plan.runs, rows, strict=True):
        assert {k: row[k] for k in spec.params} == spec.params
        failing = spec.params["controller.K"] == 0.6 and spec.params[
            "units[0,1].max_speed"] == 0.1
        assert row["status"] == ("error" if failing else "ok")
        if failing:  # a run that raises is a row with its message
            assert row["error"].startswith("RuntimeError: injected failure at K = 0.6")
            assert row["final_error_max"] is None


@pytest.mark.parametrize("index", [1, 13])
def test_row_metrics_match_an_independent_evaluation(
        local: tuple[Path, Any, list[dict[str, Any]]], sweep_file: Path, index: int) -> None:
    spec = expand(load_sweep(sweep_file)).runs[index]
    row = local[2][index]
    sc = cq.scenario_from_dict(spec.document)
    res = cq.simulate(sc, spec.backend, duration=0.2)
    err = np.abs(res.coverage[-1] - res.desired[-1])
    assert row["final_error"] == err.tolist() and row["final_error_max"] == err.max()
    P = res.positions  # brute force over all pairs and samples
    centre = np.linalg.norm(P[:, :, None] - P[:, None, :], axis=3)
    centre[:, np.arange(4), np.arange(4)] = np.inf
    gap = centre - (sc.radius[:, None] + sc.radius[None, :])
    assert row["min_unit_distance"] == pytest.approx(centre.min(), abs=1e-12)
    assert row["min_unit_gap"] == pytest.approx(gap.min(), abs=1e-12)
    clear = np.hypot(P[..., 0] - 3.0, P[..., 1] - 2.0) - 0.5  # the cylinder of 3b
    assert row["min_obstacle_gap"] == pytest.approx((clear - sc.radius).min(), abs=1e-12)
    speed = np.linalg.norm(res.velocities, axis=2) / sc.max_speed
    assert row["max_speed_ratio"] == pytest.approx(speed.max(), abs=1e-12)
    assert row["n_steps"] == 20 and row["violated"] is False


def test_rerun_skips_everything(local: tuple[Path, Any, list[dict[str, Any]]],
                                sweep_file: Path, caplog: pytest.LogCaptureFixture,
                                capfd: pytest.CaptureFixture[str]) -> None:
    out, _, rows = local
    with caplog.at_level(logging.INFO, logger="capswarm_qp"):
        again = cq.sweep(sweep_file, out, workers=2, progress=False)
    assert (again.skipped, again.ran, again.startup_time) == (24, 0, 0.0)  # no cluster
    assert read_rows(out).to_pylist() == rows
    # the library logs what it did and prints nothing; the command line shows the record
    said = [r for r in caplog.records if r.name == "capswarm_qp.study.engine"]
    assert [r.levelno for r in said] == [logging.INFO] and "nothing to run" in said[0].message
    assert capfd.readouterr().err == ""
    assert main(["sweep", str(sweep_file), "--out", str(out), "--no-progress"]) == 0
    err = capfd.readouterr().err
    assert "capswarm: sweep " in err and "nothing to run" in err
    assert logging.getLogger("capswarm_qp").handlers == [
        h for h in logging.getLogger("capswarm_qp").handlers
        if isinstance(h, logging.NullHandler)]  # the command's handler is gone


def test_report_tables_agree_with_the_rows(
        local: tuple[Path, Any, list[dict[str, Any]]], tmp_path: Path) -> None:
    out, _, rows = local
    written = write_report(out, tmp_path, metric="final_error_max")
    assert {p.suffix for p in written} == {".png", ".md"} and len(written) == 3
    text = (tmp_path / "summary.md").read_text()
    for backend in ("pinv", "qp"):
        sel = [r for r in rows if r["backend"] == backend]
        ok = [r for r in sel if r["status"] == "ok"]
        assert f"| {backend} | 12 | {12 - len(ok)} |" in text
        med = np.median([r["final_error_max"] for r in ok])
        assert f"{med:.3g} [" in text


@pytest.fixture(scope="module")
def dask_cluster() -> Iterator[tuple[str, dict[str, subprocess.Popen[bytes]]]]:
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 (no nanny, so
    that killing a worker's process kills the worker), with the workers by address."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    quiet: dict[str, Any] = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host",
                               "127.0.0.1", "--port", str(port), "--no-dashboard"], **quiet)]
    procs += [subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nthreads",
                                "1", "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
                               **quiet) for _ in range(2)]
    try:
        from distributed import Client

        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
            pids = client.run(os.getpid)
        by_pid = {p.pid: p for p in procs[1:]}
        yield address, {addr: by_pid[pid] for addr, pid in pids.items()}
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_a_dask_scheduler_and_workers_give_the_same_rows(
        local: tuple[Path, Any, list[dict[str, Any]]], sweep_file: Path, tmp_path: Path,
        dask_cluster: tuple[str, dict[str, subprocess.Popen[bytes]]]) -> None:
    address, _ = dask_cluster
    summary = cq.sweep(sweep_file, tmp_path, scheduler=address, simulate_fn=FAILING,
                       progress=False)
    rows = read_rows(tmp_path).to_pylist()
    assert (summary.ran, summary.errors) == (24, 4)
    assert comparable(rows) == comparable(local[2])
    assert len({r["worker"] for r in rows}) == 2


def test_a_worker_killed_mid_sweep_loses_nothing(
        sweep_file: Path, tmp_path: Path,
        dask_cluster: tuple[str, dict[str, subprocess.Popen[bytes]]]) -> None:
    from distributed import Client

    address, workers = dask_cluster
    path = tmp_path / "long.toml"
    path.write_text("trajectories = 7\n" + SWEEP.replace("duration = 0.2", "duration = 0.4"))
    victim, survivor = list(workers)
    lost: list[str] = []
    rows_seen = []

    def kill_with_work_in_flight(row: dict[str, Any]) -> None:
        rows_seen.append(row)
        if len(rows_seen) != 2:
            return
        deadline = time.monotonic() + 30
        while not (tasks := spy.processing()[victim]):  # until the victim holds a run
            assert time.monotonic() < deadline
            time.sleep(0.01)
        lost.extend(str(t).split("-")[2] for t in tasks)
        workers[victim].send_signal(signal.SIGKILL)
        workers[victim].wait(timeout=10)

    with Client(address, timeout=30) as spy:
        summary = cq.sweep(path, tmp_path / "out", scheduler=address, progress=False,
                           on_row=kill_with_work_in_flight)
    assert workers[victim].returncode == -signal.SIGKILL and lost
    raw = pq.read_table(tmp_path / "out" / "rows").column("run_key").to_pylist()
    plan = expand(load_sweep(path))
    assert collections.Counter(raw) == collections.Counter(s.key for s in plan.runs)
    assert summary.ran == 24 and summary.errors == 0
    rows = {r["run_key"]: r for r in read_rows(tmp_path / "out").to_pylist()}
    assert all(rows[k]["worker"] == survivor for k in lost)  # recomputed elsewhere
    assert {r["worker"] for r in rows_seen[2:]} == {survivor}
    spec = plan.runs[5]  # trajectories: every 7th sample of the 41, and the last
    with np.load(tmp_path / "out" / "trajectories" / f"{spec.key}.npz") as traj:
        res = cq.simulate(cq.scenario_from_dict(spec.document), spec.backend, duration=0.4)
        idx = [0, 7, 14, 21, 28, 35, 40]
        np.testing.assert_array_equal(traj["t"], res.t[idx])
        np.testing.assert_array_equal(traj["positions"], res.positions[idx])
        np.testing.assert_array_equal(traj["velocities"], res.velocities[idx[:-1]])
    assert len(list((tmp_path / "out" / "trajectories").glob("*.npz"))) == 24


def start_slow_sweep(tmp_path: Path) -> tuple[subprocess.Popen[str], Path, Path]:
    """``capswarm sweep`` of 4 s runs on 2 workers in a process group of its own: the
    process, its sweep file and its results folder."""
    path = tmp_path / "slow.toml"
    path.write_text(SWEEP.replace("duration = 0.2", "duration = 4.0"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "capswarm_qp", "sweep", str(path), "--out",
                             str(out), "--workers", "2", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=interruptible_group)
    return proc, path, out


def test_ctrl_c_keeps_completed_rows_and_a_rerun_completes(sweep_file: Path,
                                                           tmp_path: Path) -> None:
    proc, path, out = start_slow_sweep(tmp_path)
    deadline = time.monotonic() + 120
    while len(list((out / "rows").glob("part-*.parquet"))) < 3:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C in a terminal: client and workers
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "rerun the same command to resume" in err, err
    assert "Traceback" not in err, err  # the workers leave Ctrl-C to the client
    stored = read_rows(out).to_pylist()
    assert 3 <= len(stored) < 24 and all(r["status"] == "ok" for r in stored)
    # the resume's runs are stubs of 0.1 s: what is checked is which runs it makes
    summary = cq.sweep(path, out, workers=2, progress=False, simulate_fn=testing.simulate_briefly)
    assert summary.skipped == len(stored) and summary.ran == 24 - len(stored)
    assert summary.errors == 0
    raw = pq.read_table(out / "rows").column("run_key").to_pylist()
    assert sorted(raw) == sorted(s.key for s in expand(load_sweep(path)).runs)


def test_retry_errors_reruns_only_the_failed_runs(
        local: tuple[Path, Any, list[dict[str, Any]]], sweep_file: Path) -> None:
    out, _, before = local  # now with cq.simulate, which does not raise
    summary = cq.sweep(sweep_file, out, workers=2, retry_errors=True, progress=False)
    after = read_rows(out).to_pylist()
    assert (summary.skipped, summary.ran, summary.errors) == (20, 4, 0)
    assert [r["status"] for r in after] == ["ok"] * 24
    failed = {r["run_key"] for r in before if r["status"] == "error"}
    assert comparable([r for r in after if r["run_key"] not in failed]) == comparable(
        [r for r in before if r["run_key"] not in failed])


def test_sigterm_stops_the_sweep_with_143_and_keeps_completed_rows(tmp_path: Path) -> None:
    """``kill PID`` (SIGTERM, as batch schedulers and ``timeout`` send it) to the client
    alone: 128 + 15, the rows so far stored, the workers closed with the client."""
    proc, path, out = start_slow_sweep(tmp_path)
    deadline = time.monotonic() + 120
    while not list((out / "rows").glob("part-*.parquet")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, (proc.returncode, err)
    assert "interrupted by SIGTERM: " in err and "rerun the same command to resume" in err
    assert "Traceback" not in err, err
    stored = read_rows(out).to_pylist()
    assert 1 <= len(stored) < 24 and all(r["status"] == "ok" for r in stored)
    deadline = time.monotonic() + 30
    while True:  # the LocalCluster's processes end with the client
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "worker processes outlived the client"
        time.sleep(0.1)


def test_workers_drop_the_traceback_of_a_heartbeat_at_shutdown(
        caplog: pytest.LogCaptureFixture) -> None:
    """The traceback distributed logs when a worker's heartbeat meets the closing
    scheduler (seen beside the one-line message after SIGTERM) is dropped; other errors
    of the worker are kept."""
    import logging

    from capswarm_qp.study import engine

    log = logging.getLogger("distributed.worker")
    engine.QuietShutdown().setup(None)
    try:
        with caplog.at_level(logging.ERROR, logger="distributed.worker"):
            try:
                raise OSError("Stream is closed")
            except OSError:
                log.exception(engine.HEARTBEAT_FAILURE)
                log.exception("Unexpected exception during heartbeat. Closing worker.")
    finally:
        log.removeFilter(engine._not_a_heartbeat_failure)
    assert [r.getMessage() for r in caplog.records] == [
        "Unexpected exception during heartbeat. Closing worker."]
