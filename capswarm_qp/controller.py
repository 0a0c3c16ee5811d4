"""The controller: builds each step's problem and hands it to the chosen backend."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .backends.pinv import solve_pinv
from .backends.qp import QPBackend, QPOptions
from .errors import OptionError
from .scenario import Scenario
from .solution import StepSolution
from .step import StepBuilder, StepProblem

BACKENDS = ("pinv", "qp")


class Controller:
    """Velocity controller for one scenario.

    Args:
        scenario: A validated :class:`~capswarm_qp.scenario.Scenario`.
        backend: ``"pinv"`` (the paper's law) or ``"qp"`` (the optimisation problem).
        **options: Overrides of the scenario's ``[controller]`` settings, e.g.
            ``promote=False`` or ``max_iterations=1000``; for ``backend="qp"`` also the
            fields of :class:`~capswarm_qp.backends.qp.QPOptions` (``formulation``,
            ``solver``, ``distance_constraints``, ``facets``, ``weight``, ...).

    Raises:
        OptionError: unknown backend or option, or an invalid option value.
    """

    def __init__(self, scenario: Scenario, backend: str = "pinv", **options: Any) -> None:
        if backend not in BACKENDS:
            raise OptionError(f"unknown backend {backend!r} (expected one of: "
                              f"{', '.join(BACKENDS)})")
        current = dataclasses.asdict(scenario.controller)
        qp_fields = {f.name for f in dataclasses.fields(QPOptions)} if backend == "qp" else set()
        ctrl_opts = {k: v for k, v in options.items() if k not in qp_fields}
        qp_opts = {k: v for k, v in options.items() if k in qp_fields}
        for key, value in ctrl_opts.items():
            if key not in current:
                allowed = sorted(set(current) | qp_fields)
                raise OptionError(f"unknown option {key!r} for backend {backend!r} "
                                  f"(expected one of: {', '.join(allowed)})")
            _check_option(key, value, current[key])
        self.qp_options = _qp_options(qp_opts) if backend == "qp" else None
        self.scenario = scenario
        self.backend = backend
        self.options = dict(options)
        self.settings = dataclasses.replace(scenario.controller, **ctrl_opts)
        self.qp: QPBackend | None = None
        if self.qp_options is not None:
            self.qp = QPBackend(scenario.n_units, self.settings, self.qp_options)
        self.builder = StepBuilder(
            scenario, self.settings,
            distance_rows=self.qp_options is not None and self.qp_options.distance_constraints)

    def build(self, positions: NDArray[np.float64], t: float) -> StepProblem:
        """The step problem at ``positions`` ``(n, 3)`` [m] and time ``t`` [s]."""
        return self.builder.build(positions, t)

    def solve(self, problem: StepProblem) -> StepSolution:
        """Solve a step problem with this controller's backend."""
        if self.qp is not None:
            from .distance import DistanceRows

            rows = problem.rows if problem.rows is not None else DistanceRows.empty()
            return self.qp.solve(problem, rows)
        return solve_pinv(problem, self.settings)

    def run_step(
        self, positions: NDArray[np.float64], t: float
    ) -> tuple[StepProblem, StepSolution]:
        """Build and solve one step, timing both parts."""
        t0 = time.perf_counter()
        problem = self.build(positions, t)
        t1 = time.perf_counter()
        sol = self.solve(problem)
        t2 = time.perf_counter()
        sol.build_time, sol.solve_time = t1 - t0, t2 - t1
        return problem, sol

    def step_full(self, positions: NDArray[np.float64], t: float) -> StepSolution:
        """Build and solve one step; the solution with its diagnostics."""
        return self.run_step(positions, t)[1]

    def step(self, positions: NDArray[np.float64], t: float) -> NDArray[np.float64]:
        """Commanded velocities ``(n, 3)`` [m/s] at ``positions`` and time ``t``."""
        return self.step_full(positions, t).qdot


def _check_option(key: str, value: Any, current: Any) -> None:
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise OptionError(f"option {key!r}: expected true or false, got {value!r}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise OptionError(f"option {key!r}: expected a number, got {value!r}")
    if not np.isfinite(value) or value < 0:
        raise OptionError(f"option {key!r}: must be a finite number >= 0, got {value!r}")
    if isinstance(current, int) and not isinstance(value, int):
        raise OptionError(f"option {key!r}: expected an integer, got {value!r}")
    # the same rules as the scenario loader's
    if key in _POSITIVE and value <= 0:
        raise OptionError(f"option {key!r}: must be > 0, got {value!r}")
    if key in _BELOW_ONE and value >= 1:
        raise OptionError(f"option {key!r}: must be < 1, got {value!r}")


_POSITIVE = {"K", "rho", "obstacle_rho", "objective_rho", "rcond", "weight", "slack_penalty",
             "tolerance", "check_tolerance"}
_BELOW_ONE = {"speed_tolerance", "promote_ratio", "check_tolerance", "tolerance"}


def _qp_options(opts: dict[str, Any]) -> QPOptions:
    defaults = QPOptions()
    for key, value in opts.items():
        current = getattr(defaults, key)
        if key in ("formulation", "solver"):
            if not isinstance(value, str):
                raise OptionError(f"option {key!r}: expected a string, got {value!r}")
        elif key == "fallback":
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise OptionError(f"option 'fallback': expected a list of solver names, "
                                  f"got {value!r}")
            opts[key] = tuple(value)
        elif key == "time_limit":
            if value is not None:
                _check_option(key, value, 1.0)
                if value <= 0:
                    raise OptionError(f"option 'time_limit': must be > 0, got {value!r}")
        else:
            _check_option(key, value, current)
    return QPOptions(**opts)
