"""Closed-loop simulation: forward Euler on the holonomic model q_{k+1} = q_k + dt qdot_k."""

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
    **options: Any,
) -> Result:
    """Run the closed loop from the scenario's initial positions.

    Args:
        scenario: The scenario.
        backend: Backend name (see :class:`~capswarm_qp.controller.Controller`).
        duration: Overrides the scenario's duration [s].
        dt: Overrides the scenario's time step [s].
        progress: Called as ``progress(steps_done, steps_total)`` now and then.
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
    ctrl = Controller(scenario, backend, dt=dt, **options)

    t = dt * np.arange(steps + 1)
    pos = np.empty((steps + 1, n, 3))
    vel = np.empty((steps, n, 3))
    cov = np.empty((steps + 1, m))
    des = np.empty((steps + 1, m))
    diag: dict[str, np.ndarray] = {k: np.zeros(steps, dtype=kind)
                                   for k, kind in DIAGNOSTIC_FIELDS.items()}
    q = scenario.initial_positions.astype(float).copy()
    ctrl.reset(np.zeros((n, 3)))  # the units start at rest: the rate limit ramps up
    done = 0
    report_every = max(1, steps // 100)
    try:
        for s in range(steps):
            problem, sol = ctrl.run_step(q, t[s])
            pos[s] = q
            vel[s] = sol.qdot
            cov[s] = problem.V
            des[s] = problem.desired
            for k, v in sol.record().items():
                diag[k][s] = v
            q = q + dt * sol.qdot
            done = s + 1
            if progress is not None and (done % report_every == 0 or done == steps):
                progress(done, steps)
    except KeyboardInterrupt:
        partial = _finish(ctrl, q, t, pos, vel, cov, des, diag, done, dt, duration, backend,
                          options, complete=False)
        raise SimulationInterrupted(partial) from None
    return _finish(ctrl, q, t, pos, vel, cov, des, diag, done, dt, duration, backend, options,
                   complete=True)


def _finish(ctrl: Controller, q: np.ndarray, t: np.ndarray, pos: np.ndarray, vel: np.ndarray,
            cov: np.ndarray, des: np.ndarray, diag: dict[str, np.ndarray], done: int, dt: float,
            duration: float, backend: str, options: dict[str, Any], complete: bool) -> Result:
    sc = ctrl.scenario
    final = ctrl.build(q, t[done])
    pos[done] = q
    cov[done] = final.V
    des[done] = final.desired
    meta = {
        "scenario": sc.to_dict(), "backend": backend, "options": options, "dt": dt,
        "duration": duration, "steps": done, "complete": complete, "versions": versions(),
    }
    coverage, desired = cov[: done + 1].copy(), des[: done + 1].copy()
    if sc.modalities is not None:  # task rows (T+1, P) -> (T+1, m, K), NaN where not asked
        coverage, desired = (sc.modalities.model.grid(a, sc.n_objectives)
                             for a in (coverage, desired))
        meta["modalities"] = list(sc.modalities.names)
    return Result(t=t[: done + 1].copy(), positions=pos[: done + 1].copy(),
                  velocities=vel[:done].copy(), coverage=coverage, desired=desired,
                  diagnostics={k: v[:done].copy() for k, v in diag.items()}, meta=meta)
