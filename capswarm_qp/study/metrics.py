"""Figures of merit of one run, as the scalar (and per-objective list) columns of a row.

Gaps are surface gaps: centre distance minus both radii (unit-unit), or centre-to-surface
distance minus the unit's radius (unit-obstacle). A *distance violation* is a sample at
which some gap is below ``safety.d_safe`` (by more than :data:`GAP_TOLERANCE`).

Where the run left its units (:mod:`capswarm_qp.sim.outcome`): units still moving,
serving (unit, row) pairs blind at the end, the farthest unit from the objectives, the
deepest excursion below the ground and beyond the fence, the distance flown and the
deadlocks (standstills with the task unmet).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..enums import Stage
from ..geometry.neighbours import unit_gaps
from ..scenario.record import Scenario
from ..sim.outcome import outcome
from ..sim.result import Result

#: Gaps below d_safe by less than this [m] are rounding, not violations.
GAP_TOLERANCE = 1e-9
#: Samples per block of the vectorised all-pairs gap evaluation (small swarms).

#: Metric columns (name -> pyarrow type name) every row carries; NaN/null on an error row.
METRICS: dict[str, str] = {
    "n_steps": "int64", "complete": "bool",
    "final_error": "list<double>", "final_error_max": "double",
    "final_V": "list<double>", "final_Vd": "list<double>",
    "settling_time": "list<double>", "settling_time_max": "double", "settled": "bool",
    "min_unit_distance": "double", "min_unit_gap": "double",
    "min_obstacle_clearance": "double", "min_obstacle_gap": "double",
    "unit_violation_steps": "int64", "obstacle_violation_steps": "int64",
    "distance_violations": "int64", "violated": "bool",
    "max_speed_ratio": "double", "iterations_mean": "double", "iterations_max": "int64",
    "unconverged_steps": "int64", "promoted_steps": "int64", "prioritised_steps": "int64",
    "clipped_steps": "int64",
    "fallbacks": "int64", "fallback_steps": "int64", "pinv_fallback_steps": "int64",
    "rows_max": "int64", "relaxed_steps": "int64", "max_relaxation": "double",
    "build_time_mean": "double", "solve_time_mean": "double", "solve_time_p90": "double",
    "solve_time_max": "double",
    "moving_units": "int64", "blind_pairs": "int64", "final_farthest": "double",
    "below_ground": "double", "outside_fence": "double", "flown_total": "double",
    "deadlocks": "int64", "deadlocked_at_end": "bool",
}
#: Columns that depend on the machine and the moment, not on the run's inputs.
TIMING: frozenset[str] = frozenset({
    "build_time_mean", "solve_time_mean", "solve_time_p90", "solve_time_max", "wall_time",
    "cpu_time",
    "host", "worker", "pid", "started_at", "finished_at"})
#: Columns ``capswarm sweep-report`` can draw (``--metric``, ``[report] metric``): every
#: metric and the run's wall time [s].
REPORT_METRICS: frozenset[str] = frozenset(METRICS) | {"wall_time"}


def obstacle_gaps(result: Result, sc: Scenario) -> NDArray[np.float64]:
    """Smallest unit-obstacle surface gap per sample ``(T,)`` [m] (inf without obstacles)."""
    if sc.obstacles.count == 0:
        return np.full(result.t.shape, np.inf)
    T1, n, _ = result.positions.shape
    d, _ = sc.obstacles.surface_distance(result.positions.reshape(-1, 3))
    gap = d.reshape(T1, n, sc.obstacles.count) - sc.radius[None, :, None]
    return gap.reshape(T1, -1).min(axis=1)


def run_metrics(result: Result, sc: Scenario) -> dict[str, Any]:
    """The :data:`METRICS` of a run of ``sc``."""
    d_safe = sc.safety.d_safe
    err = np.abs(result.coverage[-1] - result.desired[-1])
    settle = result.settling_time(0.02)
    centre, gaps = unit_gaps(result.positions, sc.radius, d_safe + 1.0)
    ogaps = obstacle_gaps(result, sc)
    unit_bad = int(np.count_nonzero(gaps < d_safe - GAP_TOLERANCE))
    obst_bad = int(np.count_nonzero(ogaps < d_safe - GAP_TOLERANCE))
    any_bad = int(np.count_nonzero((gaps < d_safe - GAP_TOLERANCE)
                                   | (ogaps < d_safe - GAP_TOLERANCE)))
    diag = result.diagnostics
    ratio = result.speed_ratio(sc.max_speed)
    it = diag.get("iterations", np.zeros(0))
    solve = diag.get("solve_time", np.zeros(0))
    build = diag.get("build_time", np.zeros(0))
    fb = diag.get("fallbacks", np.zeros(0))
    stage = diag.get("stage", np.zeros(0))

    def _sum(name: str, fn: Any = np.count_nonzero) -> int:
        return int(fn(diag[name])) if name in diag and diag[name].size else 0

    return {
        "n_steps": result.n_steps, "complete": bool(result.meta.get("complete", True)),
        "final_error": [float(v) for v in err], "final_error_max": float(err.max()),
        "final_V": [float(v) for v in result.coverage[-1]],
        "final_Vd": [float(v) for v in result.desired[-1]],
        "settling_time": [float(v) for v in settle],
        "settling_time_max": float(settle.max()), "settled": bool(np.all(np.isfinite(settle))),
        "min_unit_distance": float(centre.min()),
        "min_unit_gap": float(gaps.min()),
        "min_obstacle_clearance": float(result.obstacle_clearance(sc.obstacles).min()),
        "min_obstacle_gap": float(ogaps.min()),
        "unit_violation_steps": unit_bad, "obstacle_violation_steps": obst_bad,
        "distance_violations": any_bad, "violated": any_bad > 0,
        "max_speed_ratio": float(ratio.max()) if ratio.size else 0.0,
        "iterations_mean": float(it.mean()) if it.size else 0.0,
        "iterations_max": int(it.max()) if it.size else 0,
        "unconverged_steps": int(np.count_nonzero(~diag["converged"]))
        if "converged" in diag else 0,
        "promoted_steps": _sum("promoted"), "prioritised_steps": _sum("prioritised"),
        "clipped_steps": _sum("clipped"),
        "fallbacks": int(fb.sum()) if fb.size else 0,
        "fallback_steps": int(np.count_nonzero(fb)) if fb.size else 0,
        "pinv_fallback_steps": int(np.count_nonzero(stage == Stage.FALLBACK_PINV.code)),
        "rows_max": int(diag["rows"].max()) if "rows" in diag and diag["rows"].size else 0,
        "relaxed_steps": _sum("relaxed"),
        "max_relaxation": float(diag["max_relaxation"].max())
        if "max_relaxation" in diag and diag["max_relaxation"].size else 0.0,
        "build_time_mean": float(build.mean()) if build.size else 0.0,
        "solve_time_mean": float(solve.mean()) if solve.size else 0.0,
        "solve_time_p90": float(np.percentile(solve, 90)) if solve.size else 0.0,
        "solve_time_max": float(solve.max()) if solve.size else 0.0,
        **_where(result, sc),
    }


def _where(result: Result, sc: Scenario) -> dict[str, Any]:
    """The outcome columns of :data:`METRICS` (module docstring)."""
    o = outcome(result, sc)
    end = float(result.t[-1]) if result.t.size else 0.0
    return {
        "moving_units": int(o.moving.size), "blind_pairs": int(o.blind.shape[0]),
        "final_farthest": o.final_farthest, "below_ground": o.below_ground,
        "outside_fence": o.outside_fence, "flown_total": float(o.flown.sum()),
        "deadlocks": len(o.deadlocks),
        "deadlocked_at_end": any(d.end >= end for d in o.deadlocks),
    }
