"""``capswarm bench --batch B1,B2,...``: cost per run-step of batched stepping.

For every size (n, m) and batch size B, the B scenarios ``bench_scenario(n, m, seed + b)``
(the benchmark's own random scenarios, one seed per swarm: every value differs) run
``steps`` closed-loop steps through :func:`~capswarm_qp.sim.batch.simulate_batch` with
the pinv backend; the figure is the best of ``repeat`` wall times divided by B x steps
(whole closed loop: build, solve, integration, results). The first ``min(B, alone)`` of
the same scenarios run one by one through :func:`~capswarm_qp.simulate` give the
reference cost per run-step. The speed correction's iteration counts are reported with
it: a batch step lasts as long as its slowest swarm's correction loop.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_atomic
from ..errors import OptionError
from ..sim.batch import simulate_batch
from ..sim.simulate import simulate, versions
from .bench import _blas, bench_scenario

DEFAULT_BATCHES = (1, 4, 16, 64, 256, 1024)


def parse_batches(text: str) -> list[int]:
    """``"1,4,16"`` -> ``[1, 4, 16]``."""
    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise OptionError(f"--batch: expected batch sizes like 1,4,16, got {text!r}"
                          ) from None
    if not out or min(out) < 1:
        raise OptionError(f"--batch: batch sizes must be integers >= 1, got {text!r}")
    return out


def run_batch_bench(sizes: Sequence[tuple[int, int]], batches: Sequence[int], steps: int = 50,
                    seed: int = 0, repeat: int = 3, alone: int = 16,
                    options: dict[str, Any] | None = None,
                    progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The batch benchmark; JSON-ready results (times in us per run-step)."""
    from threadpoolctl import threadpool_limits

    if steps < 1 or repeat < 1:
        raise OptionError("--steps and the repeat count must be >= 1")
    options = dict(options or {})
    rows = []
    with threadpool_limits(1):
        blas = _blas()
        for n, m in sizes:
            pool = [bench_scenario(n, m, seed + b) for b in range(max(batches))]
            duration = steps * pool[0].dt
            for B in batches:
                if progress is not None:
                    progress(f"{n}x{m} B={B}")
                ref_count = min(alone, B)
                single = np.inf
                for _ in range(repeat):
                    t0 = time.perf_counter()
                    for sc in pool[:ref_count]:
                        simulate(sc, duration=duration, **options)
                    single = min(single, time.perf_counter() - t0)
                single_us = single / (ref_count * steps) * 1e6
                best = np.inf
                results: list[Any] = []
                for _ in range(repeat):
                    t0 = time.perf_counter()
                    results = simulate_batch(pool[:B], duration=duration, **options)
                    best = min(best, time.perf_counter() - t0)
                it = np.array([r.diagnostics["iterations"] for r in results])
                rows.append({"n": n, "m": m, "B": B, "steps": steps,
                             "us_per_run_step": best / (B * steps) * 1e6,
                             "one_by_one_us_per_run_step": single_us,
                             "iterations_mean": float(it.mean()),
                             "slowest_swarm_iterations_mean": float(it.max(axis=0).mean()),
                             "batches": sorted({int(r.meta.get("batch", 1))
                                                for r in results})})
    return {"format": "capswarm-qp-bench-batch/1",
            "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "blas": blas,
            "versions": versions(), "options": options,
            "settings": {"sizes": [list(s) for s in sizes], "batches": list(batches),
                         "steps": steps, "seed": seed, "repeat": repeat}, "rows": rows}


def batch_markdown(results: dict[str, Any]) -> str:
    """The curve as a markdown table."""
    lines = ["| n | m | B | us per run-step (batched) | us per run-step (one by one, "
             "first min(B, 16)) | speed-up | iterations per step (mean / slowest swarm) |",
             "|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        lines.append(f"| {r['n']} | {r['m']} | {r['B']} | {r['us_per_run_step']:.1f} | "
                     f"{r['one_by_one_us_per_run_step']:.1f} | "
                     f"{r['one_by_one_us_per_run_step'] / r['us_per_run_step']:.1f}x | "
                     f"{r['iterations_mean']:.1f} / "
                     f"{r['slowest_swarm_iterations_mean']:.1f} |")
    s = results["settings"]
    lines.append("")
    lines.append(f"{results['date']}; {s['steps']} steps, best of {s['repeat']}, seed "
                 f"{s['seed']}; options {results['options'] or 'defaults'}; BLAS "
                 f"{results['blas']}.")
    return "\n".join(lines) + "\n"


def write_batch_outputs(results: dict[str, Any], out: Path) -> list[Path]:
    """Write ``batch.json`` and ``batch.md`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "batch.json", out / "batch.md"]
    text = json.dumps(results, indent=2)
    write_atomic(paths[0], lambda fh: fh.write(text), binary=False)
    md = batch_markdown(results)
    write_atomic(paths[1], lambda fh: fh.write(md), binary=False)
    return paths
