"""The controller: builds each step's problem and hands it to the chosen backend."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..backends import BACKENDS, StepBackend, StepSolution
from ..errors import OptionError
from ..scenario.record import Scenario
from ..settings import ControllerSettings, SettingError, SettingsGroup
from ..step.area import AreaBraking, keep_in_area
from ..step.builder import StepBuilder
from ..step.plant_model import PlantModel
from ..step.problem import StepProblem
from ..values import describe, real_array, real_number


def split_options(backend: str, options: dict[str, Any], base: ControllerSettings
                  ) -> tuple[ControllerSettings, SettingsGroup | None]:
    """Controller settings with the overrides in ``options`` applied, and the backend's
    own options group; every value is checked by its declaration.

    Raises:
        OptionError: unknown backend or option, or an invalid value.
    """
    try:  # a batch of scenarios checks the same options against equal settings
        key = (backend, base, tuple((k, type(v), v) for k, v in options.items()))
        hit = _SPLIT_CACHE.get(key)
    except TypeError:  # an unhashable value: checked every time
        key, hit = None, None
    if hit is not None:
        return hit
    out = _split_options(backend, options, base)
    if key is not None:
        if len(_SPLIT_CACHE) >= 256:
            _SPLIT_CACHE.clear()
        _SPLIT_CACHE[key] = out
    return out


#: split_options' results by (backend, settings, options with their types); the values
#: are frozen settings groups.
_SPLIT_CACHE: dict[Any, tuple[ControllerSettings, SettingsGroup | None]] = {}


def _split_options(backend: str, options: dict[str, Any], base: ControllerSettings
                   ) -> tuple[ControllerSettings, SettingsGroup | None]:
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise OptionError(f"unknown backend {backend!r} (expected one of: "
                          f"{', '.join(BACKENDS)})")
    kind = BACKENDS[backend]
    ctrl_names = set(base.as_dict())
    own_names = {n for n, *_ in kind.options.declarations()} if kind.options else set()
    unknown = sorted(set(options) - ctrl_names - own_names)
    if unknown:
        allowed = sorted(ctrl_names | own_names)
        raise OptionError(f"unknown option {unknown[0]!r} for backend {backend!r} "
                          f"(expected one of: {', '.join(allowed)})")
    try:
        settings = base.updated(**{k: v for k, v in options.items() if k in ctrl_names})
        own = (kind.options.from_values({k: v for k, v in options.items() if k in own_names})
               if kind.options else None)
    except SettingError as exc:
        raise OptionError(f"option {exc.key!r}: {exc.message}") from None
    return settings, own


def check_scenario(scenario: Any) -> None:
    """Refuse anything but a :class:`~capswarm_qp.scenario.Scenario`.

    Raises:
        OptionError: naming what was passed and how to make a scenario.
    """
    if not isinstance(scenario, Scenario):
        raise OptionError(f"expected a Scenario (from load_scenario, scenario_from_dict or "
                          f"random_scenario), got {describe(scenario)}")


class Controller:
    """Velocity controller for one scenario.

    Args:
        scenario: A validated :class:`~capswarm_qp.scenario.Scenario`.
        backend: ``"pinv"`` (the paper's law) or ``"qp"`` (the optimisation problem).
        dt: The closed loop's time step [s]; default: the scenario's ``sim.dt``.
        plant: The controller's model of the units' dynamics (rate balls and distance
            rows hold on it); default: the ideal single integrator.
        **options: Overrides of the scenario's ``[controller]`` settings, e.g.
            ``promote=False`` or ``max_iterations=1000``; for ``backend="qp"`` also the
            fields of :class:`~capswarm_qp.settings.QPOptions` (``formulation``,
            ``solver``, ``distance_constraints``, ``facets``, ``weight``, ...). Each is
            checked by its declaration in :mod:`capswarm_qp.settings`.

    Raises:
        OptionError: unknown backend or option, or an invalid option value.
    """

    def __init__(self, scenario: Scenario, backend: str = "pinv", dt: float | None = None,
                 plant: PlantModel | None = None, **options: Any) -> None:
        check_scenario(scenario)
        self.settings, self.backend_options = split_options(backend, options,
                                                            scenario.controller)
        self.scenario = scenario
        self.backend = backend
        self.options = dict(options)
        self.solver: StepBackend = BACKENDS[backend].make(scenario.n_units, self.settings,
                                                          self.backend_options)
        distance_rows = bool(getattr(self.backend_options, "distance_constraints", False))
        self.dt = float(dt if dt is not None else scenario.dt)
        self.plant = plant if plant is not None else PlantModel(
            "single_integrator", self.dt, scenario.max_acceleration, scenario.max_speed)
        #: The previous command, centre of the next step's rate ball (None: no limit).
        #: A fresh controller starts from rest: its first command is within
        #: max_acceleration * dt of zero.
        self.reference: NDArray[np.float64] | None = (
            np.zeros((scenario.n_units, 3)) if self.settings.rate_limited else None)
        self.builder = StepBuilder(scenario, self.settings, distance_rows=distance_rows,
                                   dt=self.dt, plant=self.plant)
        area = scenario.work_area
        #: the work area's planes (inward normals (w, 3), offsets (w,)) and which of them
        #: bound the body rather than the centre (the ground)
        self._area = area.planes() if area.count else None
        self._area_body = np.array([name == "ground" for name in area.names], dtype=bool)
        #: the guard's braking floor for the plant in force (:meth:`retime` renews it)
        self._area_braking = self._braking()

    def reset(self, velocity: NDArray[np.float64] | None = None) -> None:
        """Forget the previous command; ``velocity`` ``(n, 3)`` [m/s], the units' measured
        velocities, becomes the reference of the next step's rate limit (None: the units
        are at rest, the reference is zero). Without rate limits there is no reference."""
        if not self.settings.rate_limited:
            self.reference = None
            return
        self.reference = (np.zeros((self.scenario.n_units, 3)) if velocity is None
                          else real_array(velocity, (self.scenario.n_units, 3), "velocity"))

    def build(self, positions: NDArray[np.float64], time: float,
              velocity: NDArray[np.float64] | None = None) -> StepProblem:
        """The step problem at ``positions`` ``(n, 3)`` [m] and time ``time`` [s] (with the
        rate limit around the previous command of :meth:`run_step`, when there is one);
        ``velocity`` is the plant's ``(n, 3)`` [m/s] (default: the previous command)."""
        return self.builder.build(positions, time, self.reference, velocity)

    def solve(self, problem: StepProblem) -> StepSolution:
        """Solve a step problem with this controller's backend."""
        return self.solver.solve(problem)

    def retime(self, dt: float) -> None:
        """Build the next steps for a period of ``dt`` [s] (a live loop whose period
        varies): the rate limit (``max_acceleration * dt`` around the previous command),
        the repulsion's one-step cap, the distance rows' braking barrier and detection
        range, and the work area's last guard. The previous command stays the reference.

        Raises:
            OptionError: ``dt`` is not a positive finite number.
            ScenarioError: the distance rows cannot hold at this period (the key named).
        """
        dt = real_number(dt, "dt")
        if dt <= 0.0:
            raise OptionError(f"dt must be > 0 s, got {dt!r}")
        if dt == self.dt:
            return
        plant = dataclasses.replace(self.plant, dt=dt)
        self.builder.retime(dt, plant)
        self.dt, self.plant = dt, plant
        self._area_braking = self._braking()

    def _braking(self) -> AreaBraking:
        safety = self.scenario.safety
        return AreaBraking(self.plant, self.settings.rate_limited, safety.brake_share,
                           safety.gamma)

    def run_step(self, positions: NDArray[np.float64], time: float,
                 velocity: NDArray[np.float64] | None = None, dt: float | None = None
                 ) -> tuple[StepProblem, StepSolution]:
        """Build and solve one step, timing both parts (``velocity``: the plant's
        measured velocities ``(n, 3)`` [m/s]; ``dt``: this step's period [s], see
        :meth:`retime`; default: the period in force)."""
        if dt is not None:
            self.retime(dt)
        t0 = _clock()
        problem = self.build(positions, time, velocity)
        t1 = _clock()
        sol = self.solve(problem)
        if problem.prioritised is not None:
            sol.prioritised = int(problem.prioritised.sum())
        if self._area is not None:
            sol.qdot = self.keep_in_area(problem.positions, sol.qdot, velocity)
        t2 = _clock()
        sol.build_time, sol.solve_time = t1 - t0, t2 - t1
        self.accept(sol)
        return problem, sol

    def keep_in_area(self, positions: NDArray[np.float64], qdot: NDArray[np.float64],
                     velocity: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """The work area's last guard on a command ``(n, 3)`` [m/s] at ``positions``, for
        the plant's velocities ``velocity`` ``(n, 3)`` [m/s] (None: the previous command,
        as :meth:`build` takes it), within the rate ball around the previous command
        (:func:`~capswarm_qp.step.area.keep_in_area`)."""
        assert self._area is not None
        sc = self.scenario
        rate = None
        if self.settings.rate_limited and self.reference is not None:
            rate = (self.reference, sc.max_acceleration * self.dt)
        return keep_in_area(positions, qdot, self._area[0], self._area[1], self._area_body,
                            sc.radius, sc.max_speed, self.dt, self._area_braking,
                            self.reference if velocity is None else velocity, rate)

    def accept(self, sol: StepSolution) -> None:
        """Record that ``sol``'s command was sent (the next step's rate-limit reference);
        :meth:`run_step` does it, callers of :meth:`build` and :meth:`solve` must."""
        if self.settings.rate_limited:
            self.reference = sol.qdot

    def step_full(self, positions: NDArray[np.float64], time: float) -> StepSolution:
        """Build and solve one step; the solution with its diagnostics."""
        return self.run_step(positions, time)[1]

    def step(self, positions: NDArray[np.float64], time: float) -> NDArray[np.float64]:
        """Commanded velocities ``(n, 3)`` [m/s] at ``positions`` and time ``time`` [s]."""
        return self.step_full(positions, time).qdot


_clock = time.perf_counter
