"""``capswarm bench`` smoke run: outputs, fields, and every run within its constraints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from capswarm_qp.errors import OptionError
from capswarm_qp.interfaces.bench import parse_sizes


def test_bench_smoke(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    p = subprocess.run([sys.executable, "-m", "capswarm_qp", "bench", "--sizes", "4x2,100x10",
                        "--steps", "50", "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    for name in ("results.json", "results.md", "latency.png"):
        assert (out / name).stat().st_size > 0
    res = json.loads((out / "results.json").read_text())
    assert res["format"] == "capswarm-qp-bench/1" and res["settings"]["steps"] == 50
    assert "blas" in res["machine"] and "numpy" in res["versions"]
    runs = res["runs"]
    assert {(r["n"], r["m"], r["backend"]) for r in runs} == {
        (4, 2, "pinv"), (4, 2, "qp"), (100, 10, "pinv"), (100, 10, "qp")}
    fields = {"step_ms_median", "step_ms_p90", "build_ms_median", "solve_ms_median",
              "task_residual_median", "task_residual_max", "max_speed_excess",
              "min_distance_margin", "success_rate", "fallbacks", "optimality_gap_mean"}
    for r in runs:
        assert fields <= set(r) and r["error"] is None and r["steps"] == 50
        assert 0 < r["build_ms_median"] <= r["step_ms_median"] <= r["step_ms_p90"]
        assert r["max_speed_excess"] <= 1e-12  # no unit above its limit, ever
        if r["backend"] == "qp":  # the distance constraints held over the whole run
            assert r["min_distance_margin"] >= 0.0
            assert r["success_rate"] == 1.0
    pinv100 = next(r for r in runs if r["backend"] == "pinv" and r["n"] == 100)
    assert pinv100["gap_steps"] > 0 and pinv100["optimality_gap_mean"] >= -1e-6
    table = (out / "results.md").read_text()
    assert table.count("\n| 100 | 10 |") == 2


@pytest.mark.parametrize("bad", ["4by2", "0x2", "4x"])
def test_parse_sizes_rejects(bad: str) -> None:
    with pytest.raises(OptionError):
        parse_sizes(bad)


def test_bench_runs_scenario_files(tmp_path: Path) -> None:
    scenarios = Path(__file__).resolve().parent.parent / "scenarios"
    files = f"{scenarios / 'orchard.toml'},{scenarios / 'site_mesh.toml'}"
    out = tmp_path / "bench"
    p = subprocess.run([sys.executable, "-m", "capswarm_qp", "bench", "--scenarios", files,
                        "--steps", "5", "--warmup", "1", "--no-gap", "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert [(r["extra"]["scenario"], r["backend"]) for r in runs] == [
        ("orchard", "pinv"), ("orchard", "qp"), ("site_mesh", "pinv"), ("site_mesh", "qp")]
    assert {(r["n"], r["m"]) for r in runs} == {(8, 4), (6, 2)}
    table = (out / "results.md").read_text()
    assert "| orchard (9 sphere, 10 capsule) |" in table and "| site_mesh (2 mesh) |" in table
    bad = subprocess.run([sys.executable, "-m", "capswarm_qp", "bench", "--scenarios",
                          str(tmp_path / "missing.toml"), "--out", str(out / "x")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "missing.toml: file not found" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (out / "x").exists()
