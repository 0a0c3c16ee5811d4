"""The formulation protocol and the registry of formulations of the qp backend.

Formulation document: ``formulations/qp.md``. A formulation says what one control step
optimises: its closed form without constraints (the shortcut of the backend) and how its
programs go down the solver chain (one program for the weighted form, the two stages of
the strict form). Adding a formulation is one file with a subclass and a
:func:`register_formulation` call (and its import in ``formulations/__init__.py``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar, cast

import numpy as np
from numpy.typing import NDArray

from ....enums import Stage
from ....geometry.distance import DistanceRows
from ....registry import FORMULATIONS as _FORMULATIONS
from ....registry import Registry
from ....settings import QPOptions
from ....step.problem import StepProblem
from ...row_space import RowSpace
from ...solution import StepSolution
from ..closed_form import ClosedForm
from ..program import Program
from ..residuals import QPSolution
from ..solvers.base import SolverAdapter

#: ``chain(prog_for, sol, x0)``: the first checked answer of the solver chain to the
#: program ``prog_for(adapter)`` (raises SolveFailure when none answers).
Chain = Callable[[Callable[[SolverAdapter], Program], StepSolution,
                  NDArray[np.float64] | None], QPSolution]


class QPFormulation(ABC):
    """What one step of the qp backend optimises."""

    #: Registry name (the ``formulation`` option).
    name: ClassVar[str]
    #: The stage recorded when the formulation's programs produce the command.
    stage: ClassVar[Stage]

    def __init__(self, opts: QPOptions) -> None:
        self.opts = opts

    @abstractmethod
    def closed_form(self, problem: StepProblem, row_space: RowSpace) -> ClosedForm:
        """The unconstrained optimum (the shortcut when it meets every constraint)."""

    @abstractmethod
    def solve(self, chain: Chain, problem: StepProblem, rows: DistanceRows,
              sol: StepSolution, x0: NDArray[np.float64] | None) -> QPSolution:
        """Solve the step's programs with ``chain``; set ``sol.stage``.

        Raises:
            SolveFailure: when the chain has no answer.
        """


#: Formulations by name (entry points: ``capswarm_qp.formulations``;
#: :data:`capswarm_qp.registry.FORMULATIONS`).
FORMULATIONS = cast("Registry[type[QPFormulation]]", _FORMULATIONS)


def register_formulation(cls: type[QPFormulation]) -> type[QPFormulation]:
    """Class decorator: make a formulation selectable by its name."""
    out: type[QPFormulation] = FORMULATIONS.register(cls)
    return out
