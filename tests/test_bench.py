"""``capswarm bench`` smoke run: outputs, fields, and every run within its constraints."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from capswarm_qp.errors import OptionError
from capswarm_qp.interfaces.bench_args import parse_sizes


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
    assert res["settings"]["steady_after"] == 1.0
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
        assert r["clip_correction_max"] <= 1e-9  # by the law itself, not the final clip
        # the steady window: 50 steps from 1 s on, after the ramp-up from rest
        assert r["steady_from"] == 100 and 0 < r["steady_ms_median"] <= r["steady_ms_p90"]
        assert r["first_second_ms_max"] > 0.0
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


BAD_BENCH = [  # (arguments, what the one line must name)
    (["--batch", "5000000", "--sizes", "20x4", "--steps", "10"], "--batch 5000000: "),
    (["--batch", "1,4", "--sizes", "4x2,12000x2"], "--sizes: size 12000x2: one swarm's batched"),
    (["--batch", "1", "--sizes", "2000000x10"], "--sizes: size 2000000x10: "),
    (["--batch", "2", "--steps", "0"], "--steps must be an integer >= 1"),
    (["--batch", "2", "--seed", "-3"], "--seed must be an integer >= 0"),
    (["--batch", "2", "--max-iterations", "-1"], "--max-iterations must be an integer >= 0"),
    (["--batch", "2", "--backends", "pinv,nope"], "--backends: unknown backend 'nope'"),
    (["--batch", "2", "--scenarios", "x.toml"], "--scenarios: not with --batch"),
    (["--batch", "2", "--warmup", "3"], "--warmup: not with --batch"),
    (["--batch", "2", "--solvers", "osqp"], "--solvers: not with --batch"),
    (["--batch", "2", "--formulations", "weighted"], "--formulations: not with --batch"),
    (["--batch", "2", "--no-gap"], "--no-gap: not with --batch"),
    (["--sizes", "100x10", "--steps", "2000000"], "--steps 2000000 and --warmup 5: "),
    (["--sizes", "4x2", "--warmup", "100000000000"], "--warmup 100000000000: "),
    (["--sizes", "2000000x10"], "--sizes: size 2000000x10: "),
    (["--sizes", "4x2", "--warmup", "-1"], "--warmup must be an integer >= 0"),
    (["--sizes", "4x2", "--backends", "pinv,nope"], "--backends: unknown backend 'nope'"),
    (["--sizes", "4x2", "--formulations", "loose"], "--formulations: unknown formulation"),
    (["--sizes", "4x2", "--law", "paper"], "--law: only with --batch"),
]


@pytest.fixture(scope="module")
def warm_checks() -> None:
    """The imports of a first check (the qp solvers), not counted in the timings."""
    from capswarm_qp.interfaces.bench_args import check_bench

    check_bench([(4, 2)], ("pinv", "qp"), ("dual-newton",))


@pytest.mark.parametrize(("args", "named"), BAD_BENCH, ids=[" ".join(a) for a, _ in BAD_BENCH])
def test_bench_refuses_every_bad_size_at_once_before_any_output(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], warm_checks: None,
        args: list[str], named: str) -> None:
    """Issue 24, item 2: batch sizes, unit and objective counts, steps, warm-up, seed,
    iteration caps, names: refused in under a second before anything is made, printed
    or written (no progress line first), one line naming the option, exit code 2."""
    from capswarm_qp.interfaces.cli import main

    out = tmp_path / "bench"
    start = time.perf_counter()
    code = main(["bench", *args, "--out", str(out)])
    elapsed = time.perf_counter() - start
    captured = capsys.readouterr()
    assert code == 2 and captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("capswarm: error: "), captured.err
    assert named in err[0] and "Traceback" not in captured.err
    assert elapsed < 1.0 and not out.exists()


def test_the_benchmark_functions_check_their_arguments_first() -> None:
    """The Python functions refuse the same (and the counts only Python passes: repeat,
    alone, non-integers) before making a scenario."""
    from capswarm_qp.interfaces.bench import run_bench
    from capswarm_qp.interfaces.bench_batch import MAX_REPEAT, run_batch_bench

    cases: list[tuple[Any, str]] = [
        (lambda: run_batch_bench([(4, 2)], [10**9], steps=1), "--batch"),
        (lambda: run_batch_bench([(4, 2)], [2], steps=2, repeat=MAX_REPEAT + 1), "repeat"),
        (lambda: run_batch_bench([(4, 2)], [2], steps=2, alone=0), "alone"),
        (lambda: run_batch_bench([(4, 2)], [2], steps=2.5), "--steps"),  # type: ignore[arg-type]
        (lambda: run_batch_bench([(4, 2)], [2], options={"max_iterations": -1}),
         "max_iterations"),
        (lambda: run_batch_bench([(4, 2)], []), "--batch"),
        (lambda: run_bench([(4, 2)], ("pinv",), steps=10**10), "--steps"),
        (lambda: run_bench([(10**400, 2)], ("pinv",)), "--sizes: size about 10^400x2"),
        (lambda: run_bench([(4, 2)], ("pinv",), warmup=True), "--warmup"),
    ]
    for call, named in cases:
        start = time.perf_counter()
        with pytest.raises(OptionError, match=named.replace("^", r"\^")):
            call()
        assert time.perf_counter() - start < 1.0, named


@pytest.mark.parametrize("bad", ["-1", "nan", "inf"])
def test_steady_after_is_checked_before_anything_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], bad: str) -> None:
    from capswarm_qp.interfaces.cli import main

    out = tmp_path / "bench"
    assert main(["bench", "--sizes", "4x2", "--steady-after", bad, "--out", str(out)]) == 2
    assert "--steady-after: expected a number of seconds >= 0" in capsys.readouterr().err
    assert not out.exists()
