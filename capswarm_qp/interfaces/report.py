"""Run summaries: the figures of merit the command line prints and the tests check."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..scenario.record import Scenario
from ..sim.outcome import REST_SPEED, Outcome, outcome
from ..sim.result import Result
from ..sim.smoothness import Smoothness, smoothness


@dataclass
class Summary:
    """Figures of merit of one run.

    Attributes:
        final_V / final_Vd: Coverage and desired coverage of each task row at the last
            sample ``(P,)`` (per objective, or per asked (objective, modality) pair).
        settling_time: Per task row, time to settle within 2 % [s] (inf: never).
        min_unit_distance: Smallest unit-unit centre distance over the run [m].
        min_obstacle_clearance: Smallest centre distance to an obstacle surface [m]
            (inf without obstacles).
        obstacles: What the obstacles are (``"8 box"``, ``"none"``).
        closest_obstacle: The obstacle of that smallest clearance, as
            ``"obstacles[c] (type)"`` (empty without obstacles).
        max_speed_ratio: Per unit, the largest commanded speed over its limit [-].
        line_of_sight: Whether, at the end, every unit holding >= 1 % of a task row's
            coverage sees its objective past the unwidened obstacles (every unit counts,
            however far it is; :mod:`capswarm_qp.sim.outcome`).
        outcome: Where the run left every unit: at rest or moving, blind, farthest from
            the objectives, below the ground or outside the fence, distance flown.
        iterations_mean / iterations_max: Speed-correction iterations per step.
        unconverged_steps: Steps whose correction did not keep the task within the
            limits (the loop hit its cap and clipped; the nearest command was penalised).
        promoted_steps: Steps with avoidance promoted to the primary task.
        prioritised_steps: Steps in which the sight priority weighed a blind unit.
        labels: Per task row, ``"objective modality"`` (empty: one implicit modality,
            rows are the objectives).
        commands: Smoothness of the commanded velocities (sign changes, acceleration,
            jerk; :mod:`capswarm_qp.sim.smoothness`).
        plant: The same for the plant's velocities; None on the ideal plant (equal to
            the commands).
        tracking_rms: RMS of |v_plant - command| over the run [m/s] (None: ideal).
        plant_name: The plant that ran.
        min_unit_gap: Smallest surface gap between two unit bodies over the run [m]
            (inf for one unit; negative: bodies overlapped).
        d_safe: The scenario's ``safety.d_safe`` [m].
        relaxed_steps: qp backend with distance rows: steps on which a distance row was
            relaxed (its slack above the solvers' tolerance): a fault, since the speed
            and rate limits could not hold every pair at its barrier; None for a run
            without distance rows.
        max_relaxation: The largest slack of a relaxed row [m/s].
        plant_info: Figures the plant measured itself (crazyflow: ``min_altitude`` [m]
            above its floor, ``max_tilt_deg``, the world's ``shift`` [m]).
    """

    final_V: NDArray[np.float64]
    final_Vd: NDArray[np.float64]
    settling_time: NDArray[np.float64]
    min_unit_distance: float
    min_obstacle_clearance: float
    max_speed_ratio: NDArray[np.float64]
    line_of_sight: bool
    iterations_mean: float
    iterations_max: int
    unconverged_steps: int
    promoted_steps: int
    prioritised_steps: int = 0
    labels: tuple[str, ...] = ()
    commands: Smoothness | None = None
    plant: Smoothness | None = None
    tracking_rms: float | None = None
    plant_name: str = "single_integrator"
    obstacles: str = "none"
    closest_obstacle: str = ""
    plant_info: dict[str, float] = field(default_factory=dict)
    outcome: Outcome | None = None
    min_unit_gap: float = float("inf")
    d_safe: float = 0.0
    relaxed_steps: int | None = None
    max_relaxation: float = 0.0


def summarize(result: Result, scenario: Scenario) -> Summary:
    """Compute the :class:`Summary` of a run of ``scenario``."""
    where = outcome(result, scenario)
    V, Vd, labels = result.task_series()
    d = result.diagnostics
    it = d.get("iterations", np.zeros(0))
    ratio = result.speed_ratio(scenario.max_speed)
    rows = "relaxed" in d and bool(d["rows"].max(initial=0) > 0)  # a run with rows
    centre = result.min_unit_distance()
    return Summary(
        min_unit_gap=float(result.min_unit_gap(scenario.radius, centre).min()),
        d_safe=scenario.safety.d_safe,
        relaxed_steps=int((d["relaxed"] > 0).sum()) if rows else None,
        max_relaxation=(float(d["max_relaxation"].max(initial=0.0))
                        if rows and "max_relaxation" in d else 0.0),
        final_V=V[-1], final_Vd=Vd[-1],
        settling_time=result.settling_time(0.02),
        min_unit_distance=float(centre.min()),
        min_obstacle_clearance=float(result.obstacle_clearance(scenario.obstacles).min()),
        obstacles=scenario.obstacles.describe(), closest_obstacle=_closest(result, scenario),
        max_speed_ratio=ratio.max(axis=0) if ratio.size else np.zeros(scenario.n_units),
        line_of_sight=where.blind.shape[0] == 0, outcome=where,
        iterations_mean=float(it.mean()) if it.size else 0.0,
        iterations_max=int(it.max()) if it.size else 0,
        unconverged_steps=int((~d["converged"]).sum()) if "converged" in d else 0,
        promoted_steps=int((d["promoted"] > 0).sum()) if "promoted" in d else 0,
        prioritised_steps=int((d["prioritised"] > 0).sum()) if "prioritised" in d else 0,
        labels=tuple(labels) if result.modalities else (),
        **_smoothness(result, scenario),
    )


def _closest(result: Result, scenario: Scenario) -> str:
    """``"obstacles[c] (type)"`` of the smallest clearance over the run."""
    obstacles = scenario.obstacles
    if obstacles.count == 0:
        return ""
    d, _ = obstacles.surface_distance(result.positions.reshape(-1, 3))
    c = int(np.argmin(d.min(axis=0)))
    return f"obstacles[{c}] ({obstacles.kind_of(c)})"


def _smoothness(result: Result, scenario: Scenario) -> dict[str, Any]:
    dt = float(result.meta.get("dt", scenario.dt))
    name = str(result.meta.get("plant", "single_integrator"))
    out: dict[str, Any] = {"commands": smoothness(result.velocities, dt), "plant_name": name,
                           "plant_info": dict(result.meta.get("plant_info") or {})}
    pv = result.plant_velocities
    if pv is not None and name != "single_integrator":
        out["plant"] = smoothness(pv, dt)
        err = pv[1:] - result.velocities  # the velocity each command asked for, reached?
        out["tracking_rms"] = float(np.sqrt(np.mean(np.einsum("kna,kna->kn", err, err))))
    return out


def format_summary(s: Summary) -> str:
    """A plain-text table of a :class:`Summary`."""
    labels = s.labels or tuple(str(j) for j in range(len(s.final_V)))
    width = max([11] + [len(label) for label in labels])
    head = "objective" if not s.labels else "objective modality"
    lines = [f"{head:<{width}} final V     Vd          |V - Vd|    settles (2 %)"]
    for label, v, vd, ts in zip(labels, s.final_V, s.final_Vd, s.settling_time, strict=True):
        settle = f"{ts:8.2f} s" if np.isfinite(ts) else "   never"
        lines.append(f"{label:<{width}} {v:<11.6f} {vd:<11.6f} {abs(v - vd):<11.2e} {settle}")
    lines.append("")
    lines.append("unit   max speed / limit")
    for i, r in enumerate(s.max_speed_ratio):
        lines.append(f"{i:<6d} {r:.6f}{'  OVER LIMIT' if r > 1.0 + 1e-9 else ''}")
    lines.append("")
    clear = (f"{s.min_obstacle_clearance:.4f} m to {s.closest_obstacle}"
             if np.isfinite(s.min_obstacle_clearance) else "no obstacles")
    gap = (f"{s.min_unit_gap:.4f} m (d_safe {s.d_safe:g} m"
           + (", BELOW IT)" if s.min_unit_gap < s.d_safe - 1e-9 else ")")
           if np.isfinite(s.min_unit_gap) else "one unit")
    lines += [
        f"min unit-unit distance     {s.min_unit_distance:.4f} m (centres)",
        f"min unit-unit gap          {gap}",
        f"obstacles                  {s.obstacles}",
        f"min obstacle clearance     {clear}",
        f"line of sight at the end   {_sight(s)}",
        f"speed-correction iters     mean {s.iterations_mean:.2f}, max {s.iterations_max}, "
        f"unconverged steps {s.unconverged_steps}",
        f"steps with promoted avoid. {s.promoted_steps}",
        f"steps with sight priority  {s.prioritised_steps}",
    ]
    if s.relaxed_steps is not None:
        lines.append("distance rows relaxed      " + (
            "never" if s.relaxed_steps == 0 else
            f"FAULT: on {s.relaxed_steps} steps, largest slack {s.max_relaxation:.3g} m/s "
            f"(the speed and rate limits could not hold every row)"))
    if s.outcome is not None:
        lines += _outcome_lines(s.outcome)
    for label, sm in (("commands", s.commands), ("plant velocity", s.plant)):
        if sm is not None:
            lines.append(f"{label + ':':<26} sign changes {100 * sm.sign_changes:.2f} %, "
                         f"acceleration p99 {sm.accel_p99:.3g} / max {sm.accel_max:.3g} "
                         f"m/s^2, jerk p99 {sm.jerk_p99:.3g} m/s^3")
    rms = "" if s.tracking_rms is None else f", tracking error RMS {s.tracking_rms:.3g} m/s"
    lines.append(f"plant                      {s.plant_name}{rms}")
    info = s.plant_info
    if "min_altitude" in info:
        lines.append(f"{'':<27}lowest unit {info['min_altitude']:.3f} m above the floor, "
                     f"largest tilt {info['max_tilt_deg']:.1f} deg (world raised "
                     f"{info['shift']:.2f} m)")
    return "\n".join(lines)


def _units(idx: NDArray[np.intp], limit: int = 8) -> str:
    """``"3 (units 0, 4, 7)"``, the list cut after ``limit``."""
    shown = ", ".join(str(int(i)) for i in idx[:limit])
    more = f", ... {len(idx) - limit} more" if len(idx) > limit else ""
    return f"{len(idx)} (unit{'s' if len(idx) > 1 else ''} {shown}{more})"


def _sight(s: Summary) -> str:
    if s.outcome is None:
        return "yes" if s.line_of_sight else "NO"
    blind = s.outcome.blind
    holding = f"holding >= {100 * s.outcome.serving_share:g} % of a row"
    if blind.shape[0] == 0:
        return f"yes (every unit {holding} sees its objective)"
    def row(p: int) -> str:
        return f"objective {p}" if not s.labels else s.labels[p]

    pairs = ", ".join(f"unit {int(i)} -> {row(int(p))}" for i, p in blind[:6])
    more = f", ... {blind.shape[0] - 6} more" if blind.shape[0] > 6 else ""
    return f"NO: {blind.shape[0]} serving pair(s) blind, {holding} ({pairs}{more})"


def _outcome_lines(o: Outcome) -> list[str]:
    moving = ("none" if o.moving.size == 0 else
              f"{_units(o.moving)}, fastest {float(o.final_speed.max()):.3g} m/s")
    far = (f"{o.final_farthest:.2f} m (at the start {o.start_farthest:.2f} m)")
    lines = [
        f"moving at the end          {moving} (at rest: <= {REST_SPEED} m/s)",
        f"farthest from objectives   {far}",
        "below the ground           "
        + ("never" if o.below_ground == 0.0 else f"NO: {o.below_ground:.3f} m deep"),
    ]
    if o.outside_fence > 0.0:
        lines.append(f"outside fence or ceiling   NO: {o.outside_fence:.3f} m")
    lines.append(f"distance flown             total {float(o.flown.sum()):.1f} m, "
                 f"most {float(o.flown.max(initial=0.0)):.1f} m")
    stuck = o.deadlocks
    lines.append("deadlocks, livelocks       " + ("none" if not stuck else
                 f"NO: {len(stuck)} ({'; '.join(d.describe() for d in stuck[:4])}"
                 f"{f'; ... {len(stuck) - 4} more' if len(stuck) > 4 else ''})"))
    return lines
