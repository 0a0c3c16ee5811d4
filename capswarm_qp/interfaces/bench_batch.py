"""``capswarm bench --batch B1,B2,...``: cost per run-step of batched stepping.

For every size (n, m) and batch size B, the B scenarios ``bench_scenario(n, m, seed + b)``
(the benchmark's own random scenarios, one seed per swarm: every value differs) run
``steps`` closed-loop steps through :func:`~capswarm_qp.sim.batch.simulate_batch` with
each backend (pinv; qp with its default options: the closed form and dual-newton
batched, the steps that need Clarabel or distance rows on each swarm's own backend); the
figure is the best of ``repeat`` wall times divided by B x steps (whole closed loop:
build, solve, integration, results). The first ``min(B, alone)`` of
the same scenarios run one by one through :func:`~capswarm_qp.simulate` give the
reference cost per run-step. The speed correction's iteration counts are reported with
it: a batch step lasts as long as its slowest swarm's correction loop; for qp also the
share of run-steps that were the closed form, batched dual-newton answers, and anything
else (the per-swarm path).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_atomic
from ..enums import Stage
from ..errors import OptionError
from ..settings import ControllerSettings
from ..sim.batch import batch_bytes, simulate_batch
from ..sim.controller import split_options
from ..sim.simulate import MAX_RESULT_BYTES, run_bytes, simulate, versions
from ..values import count
from .bench import _blas, bench_scenario
from .bench_args import bench_obstacles, check_size, gigabytes, shown

DEFAULT_BATCHES = (1, 4, 16, 64, 256, 1024)
#: Most timings a row takes the best of.
MAX_REPEAT = 100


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


def scenario_bytes(n: int, m: int, c: int) -> float:
    """Memory one random scenario of the pool holds [bytes] (an upper estimate: about
    7 kB at (4, 2) and 110 kB at (1000, 50) measured)."""
    return 16e3 + 256.0 * (n + m + c)


def check_batch_bench(sizes: Sequence[tuple[int, int]], batches: Sequence[int],
                      steps: int = 50, seed: int = 0, repeat: int = 3, alone: int = 16,
                      options: dict[str, Any] | None = None,
                      backends: Sequence[str] = ("pinv",)) -> None:
    """Refuse a batch benchmark :func:`run_batch_bench` cannot run, before any scenario
    is made (in well under a second), with the rule of :func:`~capswarm_qp.simulate`:
    counts that are not integers (batch sizes, ``steps``, ``repeat`` up to
    :data:`MAX_REPEAT`, ``alone`` >= 1, ``seed`` >= 0), unknown backends or invalid
    options, sizes beyond the random layout's bounds or whose single swarm's batched
    step (:func:`~capswarm_qp.sim.batch.batch_bytes`) needs more than
    :data:`~capswarm_qp.sim.simulate.MAX_RESULT_BYTES`, and a pool of the largest batch's
    scenarios and results beyond that bound.

    Raises:
        OptionError: naming the option (``--batch``, ``--sizes``, ``--steps``, ...).
    """
    if isinstance(batches, str | bytes) or not batches:
        raise OptionError(f"--batch: expected batch sizes like 1,4,16, got {batches!r}")
    largest = max(count(b, "--batch", 1) for b in batches)
    steps = count(steps, "--steps", 1)
    seed = count(seed, "--seed", 0)
    if count(repeat, "repeat", 1) > MAX_REPEAT:
        raise OptionError(f"repeat must be an integer from 1 to {MAX_REPEAT}, got {repeat}")
    count(alone, "alone", 1)
    if not backends:
        raise OptionError("--backends: expected at least one of pinv, qp")
    for backend in backends:
        if backend not in ("pinv", "qp"):
            raise OptionError(f"--backends: unknown backend {backend!r} (expected pinv, qp)")
        split_options(backend, dict(options or {}), ControllerSettings())
    for n0, m0 in sizes:
        n, m = check_size(n0, m0, seed)
        c = bench_obstacles(n)
        work = batch_bytes(n, m, c)
        if work > MAX_RESULT_BYTES:
            raise OptionError(f"--sizes: size {n}x{m}: one swarm's batched step needs "
                              f"{gigabytes(work)} GB of working memory (limit "
                              f"{MAX_RESULT_BYTES / 1e9:g} GB): use fewer units")
        need = largest * (scenario_bytes(n, m, c) + run_bytes(n, m, steps))
        if need > MAX_RESULT_BYTES:
            raise OptionError(f"--batch {shown(largest)}: {shown(largest)} scenarios of "
                              f"{n}x{m} and their results of {shown(steps)} step"
                              f"{'s' * (steps != 1)} would "
                              f"hold {gigabytes(need)} GB (limit "
                              f"{MAX_RESULT_BYTES / 1e9:g} GB, as a run's results): use "
                              f"smaller batches or fewer --steps")


def run_batch_bench(sizes: Sequence[tuple[int, int]], batches: Sequence[int], steps: int = 50,
                    seed: int = 0, repeat: int = 3, alone: int = 16,
                    options: dict[str, Any] | None = None,
                    progress: Callable[[str], None] | None = None,
                    backends: Sequence[str] = ("pinv",)) -> dict[str, Any]:
    """The batch benchmark; JSON-ready results (times in us per run-step). Every
    argument is checked first (:func:`check_batch_bench`)."""
    from threadpoolctl import threadpool_limits

    check_batch_bench(sizes, batches, steps, seed, repeat, alone, options, backends)
    options = dict(options or {})
    rows = []
    with threadpool_limits(1):
        blas = _blas()
        for n, m in sizes:
            if progress is not None:
                k = max(batches)
                progress(f"{n}x{m}: making {k} scenario{'s' * (k != 1)}")
            pool = [bench_scenario(n, m, seed + b) for b in range(max(batches))]
            for backend in backends:
                for B in batches:
                    if progress is not None:
                        progress(f"{backend} {n}x{m} B={B}")
                    rows.append(_measure(pool, backend, B, steps, repeat, alone, options))
    return {"format": "capswarm-qp-bench-batch/1",
            "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "blas": blas,
            "versions": versions(), "options": options,
            "settings": {"sizes": [list(s) for s in sizes], "batches": list(batches),
                         "backends": list(backends),
                         "steps": steps, "seed": seed, "repeat": repeat}, "rows": rows}


def _measure(pool: list[Any], backend: str, B: int, steps: int, repeat: int, alone: int,
             options: dict[str, Any]) -> dict[str, Any]:
    """One row of the curve: B runs of ``pool`` batched, the first min(B, alone) one by
    one."""
    n, m = pool[0].n_units, pool[0].n_objectives
    duration = steps * pool[0].dt
    ref_count = min(alone, B)
    single = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for sc in pool[:ref_count]:
            simulate(sc, backend, duration=duration, **options)
        single = min(single, time.perf_counter() - t0)
    best = np.inf
    results: list[Any] = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        results = simulate_batch(pool[:B], backend, duration=duration, **options)
        best = min(best, time.perf_counter() - t0)
    it = np.array([r.diagnostics["iterations"] for r in results])
    stage = np.array([r.diagnostics["stage"] for r in results])
    rows_in = np.array([r.diagnostics["rows"] for r in results]) > 0
    closed = (stage == Stage.CLOSED_FORM.code) & ~rows_in
    newton = (stage == Stage.STAGE2.code) & ~rows_in
    return {"backend": backend, "n": n, "m": m, "B": B, "steps": steps,
            "us_per_run_step": best / (B * steps) * 1e6,
            "one_by_one_us_per_run_step": single / (ref_count * steps) * 1e6,
            "iterations_mean": float(it.mean()),
            "slowest_swarm_iterations_mean": float(it.max(axis=0).mean()),
            "stage_shares": ({"closed_form": float(closed.mean()),
                              "dual_newton": float(newton.mean()),
                              "own_backend": float(1.0 - closed.mean() - newton.mean())}
                             if backend == "qp" else {"pinv": 1.0}),
            "batches": sorted({int(r.meta.get("batch", 1)) for r in results})}


def batch_markdown(results: dict[str, Any]) -> str:
    """The curve as a markdown table."""
    lines = ["| n | m | B | backend | us per run-step (batched) | us per run-step (one by "
             "one, first min(B, 16)) | speed-up | iterations per step (mean / slowest "
             "swarm) | qp steps: closed form / dual-newton / own backend |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        sh = r.get("stage_shares", {})
        shares = (f"{sh['closed_form']:.0%} / {sh['dual_newton']:.0%} / "
                  f"{sh['own_backend']:.0%}" if "closed_form" in sh else "-")
        lines.append(f"| {r['n']} | {r['m']} | {r['B']} | {r.get('backend', 'pinv')} | "
                     f"{r['us_per_run_step']:.1f} | "
                     f"{r['one_by_one_us_per_run_step']:.1f} | "
                     f"{r['one_by_one_us_per_run_step'] / r['us_per_run_step']:.1f}x | "
                     f"{r['iterations_mean']:.1f} / "
                     f"{r['slowest_swarm_iterations_mean']:.1f} | {shares} |")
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
