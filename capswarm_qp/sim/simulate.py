"""Closed-loop simulation: the controller's command drives a plant, one step of dt at a time.

The default plant is the paper's ideal single integrator q_{k+1} = q_k + dt qdot_k
(forward Euler of the holonomic model); ``[dynamics]`` or ``plant=`` selects another
(``formulations/plants.md``)."""

from __future__ import annotations

import math
import platform
import signal
from collections.abc import Callable
from importlib import metadata
from typing import Any

import numpy as np

from ..backends.solution import DIAGNOSTIC_FIELDS
from ..errors import CapswarmError, OptionError
from ..interrupts import deferred_signals, signal_name, stop_requests
from ..scenario.record import Scenario
from ..settings import SettingError
from ..settings.timegrid import step_count
from ..values import real_number
from .controller import Controller, check_scenario, split_options
from .plants import Plant, make_plant, plant_class
from .result import Result

#: Largest result a run may allocate [bytes].
MAX_RESULT_BYTES = 8e9


class SimulationInterrupted(CapswarmError):
    """Raised when a stop signal (Ctrl-C, SIGTERM, SIGHUP) ended a run; ``.result`` holds
    the samples up to the last whole step (``meta["complete"]`` is True when the signal
    came after the last step) and ``.signum`` the signal."""

    def __init__(self, result: Result, signum: int = signal.SIGINT) -> None:
        self.result = result
        self.signum = int(signum)
        what = ("after the last step" if result.meta.get("complete")
                else f"after {result.n_steps} steps (t = {result.t[-1]:.3f} s)")
        super().__init__(f"interrupted by {signal_name(signum)} {what}")


def versions() -> dict[str, str]:
    """Versions of Python and the packages a result depends on (looked up once per
    process: reading the packages' metadata costs some 3 ms)."""
    if not _VERSIONS:
        _VERSIONS["python"] = platform.python_version()
        for pkg in ("capswarm-qp", "numpy", "scipy"):
            try:
                _VERSIONS[pkg] = metadata.version(pkg)
            except metadata.PackageNotFoundError:
                _VERSIONS[pkg] = "not installed"
    return dict(_VERSIONS)


_VERSIONS: dict[str, str] = {}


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
            default: the scenario's ``[dynamics] model``. A plant built from a name is
            closed when the run ends (also when it is interrupted); a plant passed in is
            reset to the start and left open (close it, or use it in a ``with`` block).
        **options: Backend options (overrides of the ``[controller]`` settings).

    Returns:
        A :class:`Result`; deterministic for the same inputs.

    Raises:
        SimulationInterrupted: on Ctrl-C, SIGTERM or SIGHUP (stopped after the current
            step; a second signal stops at once), carrying the partial result.
        OptionError: invalid options, a duration that is not a whole number of steps dt,
            a run too large to allocate.
    """
    dt, duration, steps = run_length(scenario, duration, dt)
    _check_flyable(plant, scenario, backend, options)
    units = make_plant(plant, scenario, dt)
    try:  # a plant built here may hold a child process (crazyflow): always released
        ctrl = Controller(scenario, backend, dt=dt, plant=units.model(), **options)
        return _closed_loop(ctrl, units, steps, dt, duration, backend, options, progress)
    finally:
        if units is not plant:  # a plant passed in is the caller's to close (or reuse)
            units.close()


def _check_flyable(plant: str | Plant | None, scenario: Scenario, backend: str,
                   options: dict[str, Any]) -> None:
    """Refuse, before a simulator starts, commands that a vehicle plant cannot fly: a law
    without a rate limit jumps to the speed limit in one step (~200 m/s^2), and the
    crazyflow firmware then tilts units past what their thrust holds (5 of 12 flipped on
    ``urban.toml`` with the paper's law; ``formulations/plants.md``)."""
    cls = type(plant) if isinstance(plant, Plant) else plant_class(plant, scenario)
    if not cls.vehicle:
        return
    settings, _ = split_options(backend, options, scenario.controller)  # checks them too
    if not settings.rate_limited:
        raise OptionError(
            f"plant {cls.name!r} flies only rate-limited commands: law {settings.law!r} "
            f"without controller.rate_limit changes a command by up to its speed limit in "
            f"one step; use law = 'smooth' or controller.rate_limit = true")


def _closed_loop(ctrl: Controller, units: Plant, steps: int, dt: float, duration: float,
                 backend: str, options: dict[str, Any],
                 progress: Callable[[int, int], None] | None) -> Result:
    """``steps`` steps of command then plant; a stop signal ends the loop after the
    current step (:class:`SimulationInterrupted` carrying the whole partial result)."""
    scenario = ctrl.scenario
    n, m = scenario.n_units, scenario.n_task  # m: task rows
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
    signum: int | None = None
    try:
        with stop_requests() as stop:  # a signal stops the loop after the current step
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
                if stop.requested:
                    break
        signum = stop.signum
    except KeyboardInterrupt as exc:  # a second signal mid-step, or no handler (a thread)
        signum = getattr(exc, "signum", signal.SIGINT)
    with deferred_signals() as late:  # the result is assembled whole
        result = _finish(ctrl, units, t, pos, vel, plant_vel, cov, des, diag, done, dt,
                         duration, backend, options, complete=done == steps)
    signum = signum if signum is not None else late.signum
    if signum is not None:
        raise SimulationInterrupted(result, signum)
    return result


def run_length(scenario: Scenario, duration: Any = None, dt: Any = None
               ) -> tuple[float, float, int]:
    """The run's dt [s], duration [s] and number of steps, checked before anything runs:
    the overrides (finite numbers > 0) or the scenario's values, a whole number of steps,
    result arrays within :data:`MAX_RESULT_BYTES`.

    Raises:
        OptionError: naming the value at fault.
    """
    check_scenario(scenario)
    dt, duration = _time_grid(scenario, duration, dt)
    ratio = duration / dt
    need = result_bytes(scenario, ratio)
    if not math.isfinite(ratio) or need > MAX_RESULT_BYTES:
        raise OptionError(f"duration / dt = {ratio:.3g} steps would need "
                          f"{need / 1e9:.3g} GB of result arrays (limit "
                          f"{MAX_RESULT_BYTES / 1e9:g} GB): shorten the run or enlarge dt")
    try:
        steps = step_count(duration, dt)
    except SettingError as exc:
        raise OptionError(f"duration {duration:g} s with dt {dt:g} s: {exc.message}") from None
    return dt, duration, steps


def result_bytes(scenario: Scenario, steps: float) -> float:
    """Memory of the result arrays of a run of ``steps`` steps [bytes]: positions,
    velocities, coverage, desired and diagnostics, allocated up front."""
    return run_bytes(scenario.n_units, scenario.n_task, steps)  # n_task: task rows


def run_bytes(n_units: float, n_task: float, steps: float) -> float:
    """:func:`result_bytes` of a run of ``n_units`` units and ``n_task`` task rows, before
    there is a scenario (e.g. a benchmark's sizes); ``inf`` beyond floating point."""
    try:
        return float((steps + 1) * (8 * (6 * n_units + 2 * n_task) + 64))
    except OverflowError:  # integers beyond float
        return math.inf


def _time_grid(scenario: Scenario, duration: Any, dt: Any) -> tuple[float, float]:
    """The run's dt and duration [s]: the overrides (finite numbers > 0) or the
    scenario's."""
    values = []
    for name, value, default in (("dt", dt, scenario.dt),
                                 ("duration", duration, scenario.duration)):
        if value is None:
            values.append(float(default))
            continue
        number = real_number(value, name)
        if number <= 0:
            raise OptionError(f"{name} must be a finite number > 0, got {value!r}")
        values.append(number)
    return values[0], values[1]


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
        "plant": units.name, "plant_info": units.info(),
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
