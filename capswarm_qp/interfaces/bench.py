"""``capswarm bench``: both backends and the solvers, closed loop, across swarm sizes.

For every size (n units, m objectives) one random scenario (:func:`random_scenario`,
mixed speed limits so that cones bind, obstacles from 20 units on) is run for
``warmup + steps`` closed-loop steps by every configuration (backend x formulation x
solver) from the same start, at rest. Warm-up steps are excluded from every figure.
The loop then goes on to ``steady_after`` seconds (untimed) and times ``steps`` more
steps: the steady step, once the ramp-up from rest under the rate limits is over.

Per configuration: full-step latency from rest (the steps after the warm-up) median and
p90, split into build (V, J, fields, distance rows) and solve; the steady step's median
and p90, and the costliest timed step of the first second; task residual; the largest
speed over its limit and the largest correction of the final clip; the smallest distance
margin (surface gap minus d_safe, unit-unit and unit-obstacle); solver success rate and
fallbacks; for pinv, the relative optimality gap of the iterative speed
correction against the exact projection (strict qp, Clarabel, on the same step data).
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_atomic
from ..backends.row_space import RowSpace
from ..errors import OptionError
from ..geometry.neighbours import min_pair_distance
from ..scenario.generate import random_scenario
from ..scenario.record import Scenario
from ..sim.controller import Controller
from ..sim.simulate import versions
from ..sim.smoothness import smoothness
from .bench_args import DEFAULT_SIZES, bench_obstacles, check_bench


@dataclass
class BenchRun:
    """Figures of one configuration at one size (times in ms)."""

    n: int
    m: int
    backend: str
    formulation: str
    solver: str
    steps: int
    step_ms_median: float
    step_ms_p90: float
    build_ms_median: float
    solve_ms_median: float
    task_residual_median: float
    task_residual_max: float
    max_speed_excess: float
    min_distance_margin: float
    success_rate: float
    fallbacks: int
    stages: dict[str, int]
    sign_changes: float = 0.0
    accel_p99: float = 0.0
    accel_max: float = 0.0
    jerk_p99: float = 0.0
    optimality_gap_mean: float | None = None
    optimality_gap_max: float | None = None
    gap_steps: int = 0
    #: the steady window: its first step's index, median and p90 [ms] (None: not run)
    steady_from: int | None = None
    steady_ms_median: float | None = None
    steady_ms_p90: float | None = None
    #: the costliest timed step (after the warm-up) of the first second [ms]
    first_second_ms_max: float | None = None
    #: the largest change the final clip made to a command from rest [m/s]: the limits
    #: are the law's own where it is ~0 (``StepSolution.clip_correction``)
    clip_correction_max: float = 0.0
    error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def bench_scenario(n: int, m: int, seed: int) -> Scenario:
    """The scenario benchmarked at size (n, m)."""
    try:
        return random_scenario(n, m, bench_obstacles(n), seed=seed)
    except OptionError as exc:
        raise OptionError(f"size {n}x{m}: {exc}") from None


def _margins(sc: Scenario, q: np.ndarray) -> float:
    r = sc.radius
    unit = min_pair_distance(q) - 2.0 * float(r.max()) if sc.n_units > 1 else np.inf
    if sc.obstacles.count:
        d, _ = sc.obstacles.surface_distance(q)
        obs = float((d - r[:, None]).min())
    else:
        obs = np.inf
    return min(unit, obs) - sc.safety.d_safe


def run_config(sc: Scenario, backend: str, formulation: str, solver: str, steps: int,
               warmup: int, gap_reference: bool, steady_after: float = 1.0) -> BenchRun:
    """Run one configuration closed loop and measure it: from rest (``steps`` after
    ``warmup``), and steady (``steps`` from ``steady_after`` [s] on, or from the end of
    the first window if later; 0: no steady window)."""
    opts: dict[str, Any] = {}
    if backend == "qp":
        opts = {"formulation": formulation, "solver": solver}
    ctrl = Controller(sc, backend, **opts)
    ref = (Controller(sc, "qp", solver="clarabel", distance_constraints=False,
                      closed_form_shortcut=False) if gap_reference else None)
    q = sc.initial_positions.copy()
    ctrl.reset(np.zeros_like(q))  # from rest, as simulate() runs
    dt = sc.dt
    build, solve, residual, excess, margin = [], [], [], [], []
    commands: list[np.ndarray] = []
    fallbacks, ok = 0, 0
    stages: dict[str, int] = {}
    gaps: list[float] = []
    clip = 0.0
    first = round(1.0 / dt)  # the steps of the first second (after the warm-up)
    steady_from = (max(warmup + steps, round(steady_after / dt)) if steady_after > 0.0
                   else None)
    steady: list[float] = []
    early: list[float] = []
    end = warmup + steps if steady_from is None else steady_from + steps
    for k in range(end):
        t = k * dt
        t0 = time.perf_counter()
        problem = ctrl.build(q, t)
        t1 = time.perf_counter()
        sol = ctrl.solve(problem)
        t2 = time.perf_counter()
        ctrl.accept(sol)
        if warmup <= k < first:
            early.append(t2 - t0)
        if steady_from is not None and k >= steady_from:
            steady.append(t2 - t0)
            q = q + dt * sol.qdot
            continue
        if warmup + steps <= k:  # between the windows: untimed
            q = q + dt * sol.qdot
            continue
        if k >= warmup:
            build.append(t1 - t0)
            solve.append(t2 - t1)
            residual.append(sol.task_residual)
            commands.append(sol.qdot)
            excess.append(float(np.max(np.linalg.norm(sol.qdot, axis=1) / sc.max_speed - 1.0)))
            clip = max(clip, sol.clip_correction)
            fallbacks += int(sol.fallbacks > 0)
            ok += int(sol.fallbacks == 0 and sol.status == "ok")
            stages[sol.stage] = stages.get(sol.stage, 0) + 1
            if ref is not None and sol.iterations > 0 and sol.converged:
                ex = ref.solve(problem)
                if ex.stage == "stage2":
                    row_space = RowSpace(problem.J, sc.controller.rcond)
                    qd = (row_space.pinv(problem.task)
                          + row_space.project(problem.u.reshape(-1))).reshape(-1, 3)
                    d_ex = float(np.sum((ex.qdot - qd) ** 2))
                    d_it = float(np.sum((sol.qdot - qd) ** 2))
                    if d_ex > 0:
                        gaps.append((d_it - d_ex) / d_ex)
        q = q + dt * sol.qdot
        if k >= warmup:
            margin.append(_margins(sc, q))
    total = np.array(build) + np.array(solve)
    ms = 1e3
    smooth = smoothness(np.array(commands), dt)
    return BenchRun(
        n=sc.n_units, m=sc.n_objectives, backend=backend,
        formulation=formulation if backend == "qp" else "-",
        solver=solver if backend == "qp" else "-", steps=steps,
        step_ms_median=float(np.median(total) * ms),
        step_ms_p90=float(np.percentile(total, 90) * ms),
        build_ms_median=float(np.median(build) * ms),
        solve_ms_median=float(np.median(solve) * ms),
        task_residual_median=float(np.median(residual)),
        task_residual_max=float(np.max(residual)),
        max_speed_excess=max(0.0, float(np.max(excess))),
        min_distance_margin=float(np.min(margin)),
        success_rate=ok / steps, fallbacks=fallbacks, stages=stages,
        optimality_gap_mean=float(np.mean(gaps)) if gaps else None,
        optimality_gap_max=float(np.max(gaps)) if gaps else None,
        gap_steps=len(gaps), sign_changes=smooth.sign_changes, accel_p99=smooth.accel_p99,
        accel_max=smooth.accel_max, jerk_p99=smooth.jerk_p99,
        steady_from=steady_from,
        steady_ms_median=float(np.median(steady) * ms) if steady else None,
        steady_ms_p90=float(np.percentile(steady, 90) * ms) if steady else None,
        first_second_ms_max=float(np.max(early) * ms) if early else None,
        clip_correction_max=clip,
    )


def _blas() -> str:
    try:
        from threadpoolctl import threadpool_info

        return ", ".join(f"{i.get('internal_api')} {i.get('version')} "
                         f"({i.get('num_threads')} threads)" for i in threadpool_info())
    except ImportError:  # pragma: no cover - a dependency
        return "unknown"


def run_bench(
    sizes: Sequence[tuple[int, int]] = DEFAULT_SIZES,
    backends: Sequence[str] = ("pinv", "qp"),
    solvers: Sequence[str] = ("clarabel",),
    formulations: Sequence[str] = ("strict",),
    steps: int = 50,
    warmup: int = 5,
    seed: int = 0,
    gap: bool = True,
    progress: Callable[[str], None] | None = None,
    scenarios: Sequence[Scenario] | None = None,
    steady_after: float = 1.0,
) -> dict[str, Any]:
    """Run the benchmark; returns the JSON-ready results. ``scenarios`` (e.g. loaded from
    files) replace the random scenarios of ``sizes``; ``steady_after`` [s]: where the
    steady window starts (0: none). Every argument is checked first
    (:func:`check_bench`)."""
    check_bench(sizes, backends, solvers, formulations, steps, warmup, seed, scenarios)
    steady_after = steady_seconds(steady_after)
    configs = []
    for b in backends:
        if b == "pinv":
            configs.append(("pinv", "-", "-"))
        else:
            configs += [("qp", f, s) for f in formulations for s in solvers]
    from threadpoolctl import threadpool_limits

    t_start = time.time()
    with threadpool_limits(1):  # one BLAS thread: 2-thread p90s are 50-100x worse here
        blas = _blas()
        runs = _run_all(sizes, configs, steps, warmup, seed, gap, progress, scenarios,
                        steady_after)
    if scenarios is not None:
        sizes = [(sc.n_units, sc.n_objectives) for sc in scenarios]
    results = _results(runs, sizes, steps, warmup, seed, t_start)
    results["settings"]["steady_after"] = steady_after
    results["machine"]["blas"] = blas
    return results


def steady_seconds(value: float) -> float:
    """``--steady-after`` checked: a finite number of seconds >= 0."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            np.isfinite(value) and value >= 0.0):
        raise OptionError(f"--steady-after: expected a number of seconds >= 0, got "
                          f"{value!r}")
    return float(value)


def _run_all(sizes: Sequence[tuple[int, int]], configs: list[tuple[str, str, str]], steps: int,
             warmup: int, seed: int, gap: bool, progress: Callable[[str], None] | None,
             given: Sequence[Scenario] | None = None, steady_after: float = 1.0
             ) -> list[BenchRun]:
    runs = []
    if given is not None:
        scenarios = list(given)
        sizes = [(sc.n_units, sc.n_objectives) for sc in scenarios]
    else:
        scenarios = [bench_scenario(n, m, seed) for n, m in sizes]  # fail before running
    for (n, m), sc in zip(sizes, scenarios, strict=True):
        label = "random" if given is None else sc.name
        for backend, form, solver in configs:
            if progress is not None:
                progress(f"{n}x{m} {label} {backend} {form} {solver}")
            try:
                run = run_config(sc, backend, form, solver, steps, warmup,
                                 gap_reference=gap and backend == "pinv",
                                 steady_after=steady_after)
            except OptionError as exc:  # e.g. cvxpy above its size limit
                run = BenchRun(n=n, m=m, backend=backend, formulation=form, solver=solver,
                               steps=0, step_ms_median=float("nan"),
                               step_ms_p90=float("nan"), build_ms_median=float("nan"),
                               solve_ms_median=float("nan"), task_residual_median=float("nan"),
                               task_residual_max=float("nan"), max_speed_excess=0.0,
                               min_distance_margin=float("nan"), success_rate=0.0,
                               fallbacks=0, stages={}, error=str(exc))
            run.extra["scenario"] = label
            run.extra["obstacles"] = sc.obstacles.describe()
            runs.append(run)
    return runs


def _results(runs: list[BenchRun], sizes: Sequence[tuple[int, int]], steps: int, warmup: int,
             seed: int, t_start: float) -> dict[str, Any]:
    return {
        "format": "capswarm-qp-bench/1",
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpus": __import__("os").cpu_count(), "blas": _blas()},
        "versions": versions(),
        "settings": {"sizes": [list(s) for s in sizes], "steps": steps, "warmup": warmup,
                     "seed": seed},
        "elapsed_s": time.time() - t_start,
        "runs": [asdict(r) for r in runs],
    }


def _fmt(x: float | None, spec: str) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return format(x, spec)


def markdown_table(results: dict[str, Any]) -> str:
    """The runs as a Markdown table."""
    head = ("| n | m | backend | formulation | solver | step median [ms] | step p90 [ms] | "
            "steady median / p90 [ms] | first second max [ms] | "
            "build [ms] | solve [ms] | task residual (median / max) | speed excess | "
            "min margin [m] | success | fallbacks | pinv gap (mean / max) | sign changes | "
            "accel p99 / max [m/s^2] |")
    ncols = head.count("|") - 1
    lines = [head, "|" + "|".join(["---"] * ncols) + "|"]
    for r in results["runs"]:
        if r.get("error"):
            lines.append(f"| {r['n']} | {r['m']} | {r['backend']} | {r['formulation']} | "
                         f"{r['solver']} | skipped: {r['error']} |" + " |" * (ncols - 6))
            continue
        extra = r.get("extra", {})
        where = f"{extra.get('scenario', 'random')} ({extra.get('obstacles', '-')})"
        gap = ("-" if r["optimality_gap_mean"] is None else
               f"{r['optimality_gap_mean']:.2e} / {r['optimality_gap_max']:.2e} "
               f"({r['gap_steps']} steps)")
        lines.append(
            f"| {r['n']} | {r['m']} | {r['backend']} | {r['formulation']} | {r['solver']} | "
            f"{_fmt(r['step_ms_median'], '.3f')} | {_fmt(r['step_ms_p90'], '.3f')} | "
            f"{_fmt(r.get('steady_ms_median'), '.3f')} / "
            f"{_fmt(r.get('steady_ms_p90'), '.3f')} | "
            f"{_fmt(r.get('first_second_ms_max'), '.3f')} | "
            f"{_fmt(r['build_ms_median'], '.3f')} | {_fmt(r['solve_ms_median'], '.3f')} | "
            f"{_fmt(r['task_residual_median'], '.1e')} / {_fmt(r['task_residual_max'], '.1e')}"
            f" | {_fmt(r['max_speed_excess'], '.1e')} | "
            f"{_fmt(r['min_distance_margin'], '.3f')} | {r['success_rate']:.2f} | "
            f"{r['fallbacks']} | {gap} | {100 * r.get('sign_changes', 0.0):.2f} % | "
            f"{_fmt(r.get('accel_p99'), '.3g')} / {_fmt(r.get('accel_max'), '.3g')} | "
            f"{where} |")
    m = results["machine"]
    lines.append("")
    lines.append(f"{results['date']}; {m['platform']}, {m['cpus']} CPUs; BLAS: {m['blas']}; "
                 f"{results['settings']['steps']} steps after "
                 f"{results['settings']['warmup']} warm-up steps from rest, and "
                 f"{results['settings']['steps']} steady steps from "
                 f"{results['settings'].get('steady_after', 0.0):g} s on or right after "
                 f"those if later (0: none), seed "
                 f"{results['settings']['seed']}; build and solve are of the steps from rest.")
    return "\n".join(lines) + "\n"


def plot_latency(results: dict[str, Any], path: Path) -> None:
    """Log-log plot of the median full-step latency against n, one line per config."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 5))
    ax = fig.add_subplot()
    groups: dict[str, list[tuple[int, float]]] = {}
    for r in results["runs"]:
        if r.get("error") or not np.isfinite(r["step_ms_median"]):
            continue
        label = r["backend"] if r["backend"] == "pinv" else (
            f"qp {r['formulation']} {r['solver']}")
        groups.setdefault(label, []).append((r["n"], r["step_ms_median"]))
    for label, pts in groups.items():
        pts.sort()
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("units n")
    ax.set_ylabel("median full step [ms]")
    ax.set_title("capswarm bench: latency per control step")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=110))


def write_outputs(results: dict[str, Any], out: Path) -> list[Path]:
    """Write ``results.json``, ``results.md`` and ``latency.png`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "results.json", out / "results.md", out / "latency.png"]
    text = json.dumps(results, indent=2, allow_nan=True)
    write_atomic(paths[0], lambda fh: fh.write(text), binary=False)
    md = markdown_table(results)
    write_atomic(paths[1], lambda fh: fh.write(md), binary=False)
    plot_latency(results, paths[2])
    return paths
