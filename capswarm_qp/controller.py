"""The controller: builds each step's problem and hands it to the chosen backend."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .backends.pinv import solve_pinv
from .errors import OptionError
from .scenario import Scenario
from .solution import StepSolution
from .step import StepBuilder, StepProblem

BACKENDS = ("pinv",)


class Controller:
    """Velocity controller for one scenario.

    Args:
        scenario: A validated :class:`~capswarm_qp.scenario.Scenario`.
        backend: ``"pinv"`` (the paper's law).
        **options: Overrides of the scenario's ``[controller]`` settings, e.g.
            ``promote=False`` or ``max_iterations=1000``.

    Raises:
        OptionError: unknown backend or option, or an invalid option value.
    """

    def __init__(self, scenario: Scenario, backend: str = "pinv", **options: Any) -> None:
        if backend not in BACKENDS:
            raise OptionError(f"unknown backend {backend!r} (expected one of: "
                              f"{', '.join(BACKENDS)})")
        current = dataclasses.asdict(scenario.controller)
        for key, value in options.items():
            if key not in current:
                raise OptionError(f"unknown option {key!r} for backend {backend!r} "
                                  f"(expected one of: {', '.join(sorted(current))})")
            _check_option(key, value, current[key])
        self.scenario = scenario
        self.backend = backend
        self.options = dict(options)
        self.settings = dataclasses.replace(scenario.controller, **options)
        self.builder = StepBuilder(scenario, self.settings)

    def build(self, positions: NDArray[np.float64], t: float) -> StepProblem:
        """The step problem at ``positions`` ``(n, 3)`` [m] and time ``t`` [s]."""
        return self.builder.build(positions, t)

    def solve(self, problem: StepProblem) -> StepSolution:
        """Solve a step problem with this controller's backend."""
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
