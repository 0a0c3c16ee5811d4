"""Command line and result files."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "capswarm_qp", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def test_run_writes_result_and_figures(scenarios_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    p = cli("run", str(scenarios_dir / "example_1.toml"), "--out", str(out), "--no-progress")
    assert p.returncode == 0, p.stderr
    for name in ("result.npz", "meta.json", "trajectories_3d.png", "coverage.png",
                 "top_down.png"):
        assert (out / name).stat().st_size > 0
    assert "min unit-unit distance" in p.stdout and "line of sight at the end" in p.stdout
    res = cq.Result.load(out)
    assert res.n_steps == 6000 and res.meta["complete"] is True
    assert np.abs(res.coverage[-1] - 1.0).max() <= 1e-3


def test_bad_value_exits_2_naming_the_key(scenarios_dir: Path, tmp_path: Path) -> None:
    text = (scenarios_dir / "example_1.toml").read_text().replace("max_speed = 1.0",
                                                            "max_speed = -1.0", 1)
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    p = cli("run", str(bad), "--out", str(tmp_path / "o"))
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "defaults.max_speed" in lines[0] and str(bad) in lines[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args", [("check", "absent.toml"), ("run", "absent.toml")])
def test_missing_file_exits_2(tmp_path: Path, args: tuple[str, str]) -> None:
    p = cli(*args, cwd=tmp_path)
    assert p.returncode == 2 and "file not found" in p.stderr and "Traceback" not in p.stderr


def test_check_validates(scenarios_dir: Path, tmp_path: Path) -> None:
    p = cli("check", str(scenarios_dir / "example_3a.toml"))
    assert p.returncode == 0 and "4 units, 2 objectives, 1 obstacles" in p.stdout


def test_bad_duration_option_exits_2(scenarios_dir: Path, tmp_path: Path) -> None:
    p = cli("run", str(scenarios_dir / "example_1.toml"), "--duration", "-1", "--out",
            str(tmp_path / "o"))
    assert p.returncode == 2 and "duration" in p.stderr and "Traceback" not in p.stderr


def test_result_round_trip(example: Callable[[str], cq.Scenario], tmp_path: Path) -> None:
    res = cq.simulate(example("example_3a"), duration=0.5)
    res.save(tmp_path)
    back = cq.Result.load(tmp_path)
    for name in ("t", "positions", "velocities", "coverage", "desired"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert set(back.diagnostics) == set(res.diagnostics)
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["backend"] == "pinv" and "numpy" in meta["versions"]
    assert meta["scenario"]["name"] == "example_3a"
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporary files


def test_load_truncated_or_foreign(example: Callable[[str], cq.Scenario], tmp_path: Path) -> None:
    res = cq.simulate(example("example_1"), duration=0.1)
    res.save(tmp_path)
    data = (tmp_path / "result.npz").read_bytes()
    (tmp_path / "result.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(cq.ResultError, match="truncated"):
        cq.Result.load(tmp_path)
    (tmp_path / "meta.json").write_text('{"format": "something-else"}')
    with pytest.raises(cq.ResultError, match="not a capswarm-qp result"):
        cq.Result.load(tmp_path)
    with pytest.raises(cq.ResultError, match="not found"):
        cq.Result.load(tmp_path / "nowhere")


def test_run_qp_backend_from_the_command_line(scenarios_dir: Path, tmp_path: Path) -> None:
    p = cli("run", str(scenarios_dir / "example_3a.toml"), "--backend", "qp", "--solver", "osqp",
            "--formulation", "weighted", "--duration", "2", "--out", str(tmp_path / "o"),
            "--no-figures", "--no-progress")
    assert p.returncode == 0, p.stderr
    meta = json.loads((tmp_path / "o" / "meta.json").read_text())
    assert meta["backend"] == "qp"
    assert meta["options"] == {"solver": "osqp", "formulation": "weighted"}


@pytest.mark.parametrize(("args", "needle"), [
    (("--backend", "qp", "--solver", "nope"), "solver 'nope' is unknown"),
    (("--solver", "osqp"), "need --backend qp"),
])
def test_bad_solver_flags_exit_2(scenarios_dir: Path, tmp_path: Path, args: tuple[str, ...],
                                 needle: str) -> None:
    p = cli("run", str(scenarios_dir / "example_1.toml"), *args, "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr


def test_solvers_command_lists_clarabel() -> None:
    p = cli("solvers")
    assert p.returncode == 0 and "clarabel" in p.stdout.split()
