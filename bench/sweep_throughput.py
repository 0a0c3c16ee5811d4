"""Throughput of ``capswarm sweep``: a LocalCluster against a plain loop in one process.

40 runs of Example 1 (``scenarios/example_1.toml``, identical replicates) as a plain loop
in this process (the same run function, metrics included) and as a sweep on a 2-worker
LocalCluster; each measured ``--repeats`` times. Scheduling overhead is the share of the
workers' time not spent in runs: ``1 - sum(run wall time) / (workers x sweep wall time)``,
from the first submission to the last stored row (cluster start and stop reported apart).

Each sweep is measured with 1 run per task and with the default (automatic) chunking;
the sweep's rate is given from the first submission to the last row and for the whole
``cq.sweep`` call (cluster start and warm-up included).

Usage: ``python bench/sweep_throughput.py [--duration S ...] [--repeats N]
[--chunk-size 1 auto ...] [--out FILE]``; writes ``bench/sweep_throughput.md`` (keep the
earlier sections: write to another file and paste).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import subprocess
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from capswarm_qp.study import expand, read_rows, sweep, sweepfile
from capswarm_qp.study.runner import run_chunk

ROOT = Path(__file__).resolve().parent.parent


def plan_for(duration: float, runs: int) -> sweepfile.Plan:
    doc = {"name": f"throughput_{duration:g}", "scenario": "example_1.toml",
           "replicates": runs, "run": {"duration": duration}}
    return expand(sweepfile.sweep_from_dict(doc, "<throughput>", ROOT / "scenarios"))


def _warm_process(duration: float) -> None:
    run_chunk(plan_for(duration, 1).runs)
    time.sleep(0.5)  # hold this process so that the other warm-up lands on the other one


def _run_part(duration: float, count: int) -> int:
    # one run at a time (run_chunk of several runs steps them as one batch)
    return sum(len(run_chunk([spec])) for spec in plan_for(duration, count).runs)


def ceiling(duration: float, runs: int, workers: int) -> float:
    """Runs per second of ``workers`` plain processes sharing the runs (no Dask): what
    the machine allows at this moment."""
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        list(pool.map(_warm_process, [duration] * workers))
        t0 = time.perf_counter()
        done = sum(pool.map(_run_part, [duration] * workers, [runs // workers] * workers))
        return done / (time.perf_counter() - t0)


def measure(duration: float, runs: int, workers: int, modes: list[int | None]
            ) -> dict[str, dict[str, float]]:
    """The loop, the plain processes, and one sweep per chunking mode (None: auto)."""
    plan = plan_for(duration, runs)
    t0 = time.perf_counter()
    # a plain loop, one run at a time (run_chunk of several runs steps them as one batch)
    loop = [out for spec in plan.runs for out in run_chunk([spec])]
    loop_wall = time.perf_counter() - t0
    assert all(o.row["status"] == "ok" for o in loop)
    procs = ceiling(duration, runs, workers)
    base = {"run_s": statistics.median(o.row["wall_time"] for o in loop),
            "run_cpu": statistics.median(o.row["cpu_time"] for o in loop),
            "loop_rate": runs / loop_wall, "procs_rate": procs}
    res = {}
    for chunk in modes:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            s = sweep(plan, tmp, workers=workers, progress=False, verbose=False,
                      chunk_size=chunk)
            total = time.perf_counter() - t0
            rows = read_rows(tmp).to_pylist()
        assert len(rows) == runs and all(r["status"] == "ok" for r in rows)
        busy = sum(r["wall_time"] for r in rows)
        res[label(chunk)] = {
            **base, "worker_run_s": statistics.median(r["wall_time"] for r in rows),
            "worker_run_cpu": statistics.median(r["cpu_time"] for r in rows),
            "sweep_rate": runs / s.wall_time, "call_rate": runs / total,
            "overhead": 1.0 - busy / (workers * s.wall_time), "startup": s.startup_time,
            "total": total}
    return res


def label(chunk: int | None) -> str:
    return "auto" if chunk is None else str(chunk)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, nargs="+", default=[2.0, 20.0],
                    help="simulated seconds per run (Example 1 steps at dt = 0.01 s)")
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk-size", nargs="+", default=["1", "auto"],
                    help="chunkings to measure: N runs per task, or auto (the default)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "sweep_throughput.md"))
    args = ap.parse_args()
    modes = [None if c == "auto" else int(c) for c in args.chunk_size]
    lines = ["# Sweep throughput", "",
             f"{args.runs} runs of Example 1 per measurement, {args.workers}-worker "
             f"LocalCluster against a plain loop in one process (BLAS on one thread in "
             f"both), {args.repeats} repeats; min / median over the repeats. Machine: "
             f"{os.cpu_count()} cores, shared with other jobs.", "",
             "Runs per task: 1, or auto (the default: same-shape runs in chunks of about "
             "runs / (4 x workers), each stepped as one batch).", "",
             "LocalCluster [runs/s]: from the first submission to the last stored row; "
             "whole call: the whole `cq.sweep` call (cluster start, worker warm-up, runs, "
             "close), against the loop in a process that has its imports.", "",
             "Two plain processes: the same runs split between processes without Dask, "
             "one run at a time, what the machine gives at that moment.", "",
             "| simulated duration, runs per task | run wall: loop / workers "
             "| run CPU: loop / workers | loop [runs/s] | 2 plain processes [runs/s] "
             "| LocalCluster [runs/s] | speed-up over the loop | whole call [runs/s] "
             "| whole call speed-up | scheduling overhead | cluster start "
             "| load before / after |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for duration in args.duration:
        before = subprocess.run(["uptime"], capture_output=True, text=True).stdout
        reps = [measure(duration, args.runs, args.workers, modes)
                for _ in range(args.repeats)]
        after = subprocess.run(["uptime"], capture_output=True, text=True).stdout
        load = (before.split("average:")[-1].split(",")[0].strip() + " / "
                + after.split("average:")[-1].split(",")[0].strip())
        for chunk in modes:
            res = [r[label(chunk)] for r in reps]

            def mm(key: str, fmt: str, res: list[dict[str, float]] = res) -> str:
                vals = [r[key] for r in res]
                return f"{format(min(vals), fmt)} / {format(statistics.median(vals), fmt)}"

            def ratio(key: str, res: list[dict[str, float]] = res) -> str:
                vals = [r[key] / r["loop_rate"] for r in res]
                return f"{min(vals):.2f}x / {statistics.median(vals):.2f}x"

            ovh = [100 * r["overhead"] for r in res]
            med = {k: statistics.median(r[k] for r in res) for k in res[0]}
            lines.append(
                f"| {duration:g} s, {label(chunk)} | {med['run_s']:.3f} / "
                f"{med['worker_run_s']:.3f} s | {med['run_cpu']:.3f} / "
                f"{med['worker_run_cpu']:.3f} s | {mm('loop_rate', '.2f')} "
                f"| {mm('procs_rate', '.2f')} | {mm('sweep_rate', '.2f')} "
                f"| {ratio('sweep_rate')} | {mm('call_rate', '.2f')} | {ratio('call_rate')} "
                f"| {min(ovh):.1f} % / {statistics.median(ovh):.1f} % "
                f"| {mm('startup', '.1f')} s | {load} |")
            print(lines[-1], flush=True)
    Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
