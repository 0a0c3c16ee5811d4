"""Closed-loop simulation: the controller's command drives a plant, one step of dt at a time.

The default plant is the paper's ideal single integrator q_{k+1} = q_k + dt qdot_k
(forward Euler of the holonomic model); ``[dynamics]`` or ``plant=`` selects another
(``formulations/plants.md``)."""

from __future__ import annotations

import math
import platform
from collections.abc import Callable
from importlib import metadata
from typing import Any

import numpy as np

from ..backends.solution import DIAGNOSTIC_FIELDS
from ..errors import CapswarmError, OptionError
from ..scenario.record import Scenario
from .controller import Controller
from .plants import Plant, make_plant
from .result import Result

#: Largest result a run may allocate [bytes].
MAX_RESULT_BYTES = 8e9


class SimulationInterrupted(CapswarmError):
    """Raised when a run is interrupted (Ctrl-C); ``.result`` holds the samples so far."""

    def __init__(self, result: Result) -> None:
        self.result = result
        super().__init__(f"interrupted after {result.n_steps} steps "
                         f"(t = {result.t[-1]:.3f} s)")


def versions() -> dict[str, str]:
    """Versions of Python and the packages a result depends on."""
    out = {"python": platform.python_version()}
    for pkg in ("capswarm-qp", "numpy", "scipy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def simulate(
    scenario: Scenario,
    backend: str = "pinv",
    *,
    duration: float | None = None,
    dt: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    plant: str | Plant | None = None,
    **options: Any,
) -> Result:
    """Run the closed loop from the scenario's initial positions.

    Args:
        scenario: The scenario.
        backend: Backend name (see :class:`~capswarm_qp.controller.Controller`).
        duration: Overrides the scenario's duration [s].
        dt: Overrides the scenario's time step [s].
        progress: Called as ``progress(steps_done, steps_total)`` now and then.
        plant: The units' dynamics: a name (``single_integrator``, ``first_order``,
            ``double_integrator``, ``crazyflow``) or a :class:`~capswarm_qp.sim.plants.Plant`;
            default: the scenario's ``[dynamics] model``.
        **options: Backend options (overrides of the ``[controller]`` settings).

    Returns:
        A :class:`Result`; deterministic for the same inputs.

    Raises:
        SimulationInterrupted: on KeyboardInterrupt, carrying the partial result.
    """
    for name, value in (("duration", duration), ("dt", dt)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                  or not math.isfinite(value) or value <= 0):
            raise OptionError(f"{name} must be a finite number > 0, got {value!r}")
    dt = float(dt if dt is not None else scenario.dt)
    duration = float(duration if duration is not None else scenario.duration)
    ratio = duration / dt
    n, m = scenario.n_units, scenario.n_task  # m: task rows
    # positions, velocities, coverage, desired and diagnostics are allocated up front
    need = (ratio + 1) * (8 * (6 * n + 2 * m) + 64)
    if not math.isfinite(ratio) or need > MAX_RESULT_BYTES:
        raise OptionError(f"duration / dt = {ratio:.3g} steps would need "
                          f"{need / 1e9:.3g} GB of result arrays (limit "
                          f"{MAX_RESULT_BYTES / 1e9:g} GB): shorten the run or enlarge dt")
    steps = max(1, int(round(ratio)))
    units = make_plant(plant, scenario, dt)
    ctrl = Controller(scenario, backend, dt=dt, plant=units.model(), **options)

    t = dt * np.arange(steps + 1)
    pos = np.empty((steps + 1, n, 3))
    vel = np.empty((steps, n, 3))
    plant_vel = np.empty((steps + 1, n, 3))
    cov = np.empty((steps + 1, m))
    des = np.empty((steps + 1, m))
    diag: dict[str, np.ndarray] = {k: np.zeros(steps, dtype=kind)
                                   for k, kind in DIAGNOSTIC_FIELDS.items()}
    units.reset(scenario.initial_positions)
    ctrl.reset(units.velocities)  # the units start at rest: the rate limit ramps up
    done = 0
    report_every = max(1, steps // 100)
    try:
        try:
            for s in range(steps):
                q, v_now = units.positions, units.velocities
                problem, sol = ctrl.run_step(q, t[s], v_now)
                pos[s] = q
                plant_vel[s] = v_now
                vel[s] = sol.qdot
                cov[s] = problem.V
                des[s] = problem.desired
                for k, v in sol.record().items():
                    diag[k][s] = v
                units.step(sol.qdot)
                done = s + 1
                if progress is not None and (done % report_every == 0 or done == steps):
                    progress(done, steps)
        except KeyboardInterrupt:
            partial = _finish(ctrl, units, t, pos, vel, plant_vel, cov, des, diag, done, dt,
                              duration, backend, options, complete=False)
            raise SimulationInterrupted(partial) from None
        return _finish(ctrl, units, t, pos, vel, plant_vel, cov, des, diag, done, dt, duration,
                       backend, options, complete=True)
    finally:
        units.close()


def _finish(ctrl: Controller, units: Plant, t: np.ndarray, pos: np.ndarray, vel: np.ndarray,
            plant_vel: np.ndarray, cov: np.ndarray, des: np.ndarray,
            diag: dict[str, np.ndarray], done: int, dt: float, duration: float, backend: str,
            options: dict[str, Any], complete: bool) -> Result:
    sc = ctrl.scenario
    q = units.positions
    final = ctrl.builder.build(q, t[done])
    pos[done] = q
    plant_vel[done] = units.velocities
    cov[done] = final.V
    des[done] = final.desired
    meta = {
        "scenario": sc.to_dict(), "backend": backend, "options": options, "dt": dt,
        "duration": duration, "steps": done, "complete": complete, "versions": versions(),
        "plant": units.name,
    }
    coverage, desired = cov[: done + 1].copy(), des[: done + 1].copy()
    if sc.modalities is not None:  # task rows (T+1, P) -> (T+1, m, K), NaN where not asked
        coverage, desired = (sc.modalities.model.grid(a, sc.n_objectives)
                             for a in (coverage, desired))
        meta["modalities"] = list(sc.modalities.names)
    return Result(t=t[: done + 1].copy(), positions=pos[: done + 1].copy(),
                  velocities=vel[:done].copy(), coverage=coverage, desired=desired,
                  diagnostics={k: v[:done].copy() for k, v in diag.items()}, meta=meta,
                  plant_velocities=plant_vel[: done + 1].copy())
