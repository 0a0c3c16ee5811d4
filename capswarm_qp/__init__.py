"""capswarm-qp: capability-driven control of holonomic aerial swarms.

The paper's pseudoinverse + null-space law (``backend="pinv"``) and the same step as an
optimisation problem (``backend="qp"``), built from plain step problems and solved by
interchangeable backends. The folders follow the pipeline: ``model`` (capability,
coverage), ``geometry`` (shapes, distances, shadows), ``step`` (fields, limits,
StepProblem), ``backends``, ``sim`` (controller, closed loop, results), ``interfaces``
(command line, benchmark, figures); ``scenario`` reads files, ``settings`` declares
every setting once.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .backends import BACKENDS, StepSolution
from .backends.qp.formulations import FORMULATIONS as _FORMULATIONS
from .backends.qp.solvers import available_solvers
from .enums import Backend, Formulation, Stage, Status
from .errors import CapswarmError, CapswarmWarning, OptionError, ResultError, ScenarioError
from .scenario import Scenario, load_scenario, random_scenario, scenario_from_dict
from .settings import QPOptions
from .sim import Controller, Result, SimulationInterrupted, simulate, simulate_batch
from .step import StepProblem, build_step
from .study import sweep
from .values import real_array

__version__ = "0.2.0"

# the library logs on the "capswarm_qp" logger and prints nothing; the command line shows
# its INFO records on stderr, an application configures logging as it likes
logging.getLogger(__name__).addHandler(logging.NullHandler())

#: Formulation names of the qp backend (the registry's keys).
FORMULATIONS = tuple(_FORMULATIONS)


def coverage(
    scenario: Scenario, positions: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coverage V ``(P,)`` and Jacobian J ``(P, n, 3)`` (``J[p, i, a] = dV_p / dp_i[a]``)
    of the scenario's task rows (:attr:`Scenario.task_pairs`: the objectives, or the asked
    (objective, modality) pairs) at unit positions ``(n, 3)`` [m]."""
    p = real_array(positions, (scenario.n_units, 3), "positions")
    ev = scenario.capability_model.evaluate(p, scenario.objective_positions)
    return ev.V, ev.J


__all__ = [
    "BACKENDS", "FORMULATIONS", "Backend", "CapswarmError", "CapswarmWarning", "Controller",
    "Formulation", "OptionError", "QPOptions", "Result", "ResultError", "Scenario",
    "ScenarioError", "SimulationInterrupted", "Stage", "Status", "StepProblem",
    "StepSolution", "available_solvers", "build_step", "coverage", "load_scenario",
    "random_scenario", "scenario_from_dict", "simulate", "simulate_batch", "sweep",
]
