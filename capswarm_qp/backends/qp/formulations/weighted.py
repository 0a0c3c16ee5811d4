"""The weighted formulation: min w |J x - task|^2 + |x - u|^2 under the limits.

Formulation document: ``formulations/qp.md`` (section "Weighted"). Always feasible
(x = 0 meets every constraint); e = J x - task is a variable, so the Hessian stays
diagonal.

Closed form: (I + w J^T J)^-1 (u + w J^T task) = u + J^T (I/w + J J^T)^-1 (task - J u).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from ....enums import Formulation, Stage
from ....geometry.distance import DistanceRows
from ....step.problem import StepProblem
from ...row_space import RowSpace
from ...solution import StepSolution
from ..assembly import weighted_program
from ..closed_form import ClosedForm
from ..residuals import QPSolution
from .base import Chain, QPFormulation, register_formulation


@register_formulation
class Weighted(QPFormulation):
    """One program with the task as a heavy cost (``weight`` w)."""

    name: ClassVar[str] = Formulation.WEIGHTED.value
    stage: ClassVar[Stage] = Stage.WEIGHTED

    def closed_form(self, problem: StepProblem, row_space: RowSpace) -> ClosedForm:
        n, m = problem.n, problem.m
        u = problem.u.reshape(-1)
        J = problem.J
        K = J @ J.T + np.eye(m) / self.opts.weight
        try:
            cf = u + J.T @ np.linalg.solve(K, problem.task - J @ u)
        except np.linalg.LinAlgError:  # I/w below the rounding of a singular J J^T
            return ClosedForm(u.reshape(n, 3).copy(), False,
                              "weighted closed form singular: shortcut skipped")
        return ClosedForm(cf.reshape(n, 3), True)

    def solve(self, chain: Chain, problem: StepProblem, rows: DistanceRows,
              sol: StepSolution, x0: NDArray[np.float64] | None) -> QPSolution:
        sol.stage = Stage.WEIGHTED
        prog = weighted_program(problem, rows, self.opts)
        return chain(lambda adapter: prog, sol, x0)
