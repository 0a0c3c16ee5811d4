"""capswarm-qp: capability-driven control of holonomic aerial swarms.

The paper's pseudoinverse + null-space law (``backend="pinv"``), built from plain step
problems (:mod:`capswarm_qp.step`) and solved by interchangeable backends.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .backends.qp import FORMULATIONS, QPOptions, available_solvers
from .controller import BACKENDS, Controller
from .coverage import evaluate_coverage
from .errors import CapswarmError, CapswarmWarning, OptionError, ResultError, ScenarioError
from .generate import random_scenario
from .result import Result
from .scenario import Scenario, load_scenario, scenario_from_dict
from .simulate import SimulationInterrupted, simulate
from .solution import StepSolution
from .step import StepProblem, build_step

__version__ = "0.1.0"


def coverage(
    scenario: Scenario, positions: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coverage V ``(m,)`` and Jacobian J ``(m, n, 3)`` (``J[j, i, a] = dV_j / dp_i[a]``)
    of the scenario's objectives at unit positions ``(n, 3)`` [m]."""
    p = np.asarray(positions, dtype=float)
    if p.shape != (scenario.n_units, 3):
        raise OptionError(f"positions must have shape ({scenario.n_units}, 3), got {p.shape}")
    ev = evaluate_coverage(p, scenario.objective_positions, scenario.G, scenario.A,
                           scenario.k, scenario.M)
    return ev.V, ev.J


__all__ = [
    "BACKENDS", "FORMULATIONS", "QPOptions", "available_solvers",
    "CapswarmError", "CapswarmWarning", "Controller", "OptionError", "Result", "ResultError",
    "Scenario", "ScenarioError", "SimulationInterrupted", "StepProblem", "StepSolution",
    "build_step", "coverage", "random_scenario", "load_scenario", "scenario_from_dict", "simulate",
]
