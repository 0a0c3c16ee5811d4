"""The strict (lexicographic) formulation: the task first, the secondary terms below it.

Formulation document: ``formulations/qp.md`` (section "Strict").

    stage 2:  min |x - u|^2          s.t. J x = task, C             (tried first)
    stage 1:  min |e|^2 + eps |x|^2  s.t. J x - e = task, C         (when J x = task fails)
    stage 2': min |x - u|^2          s.t. |J x - task| <= r_1 (1 + 1e-9) + 1e-12, C
              (exact-cone solvers) or J x = J x_1 (QP-only solvers)

Closed form: x* = J^+ task + N u (eq. 9), exact when J has full row rank.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from ....enums import Formulation, Stage
from ....errors import SolveFailure
from ....geometry.distance import DistanceRows
from ....step.problem import StepProblem
from ...row_space import RowSpace
from ...solution import StepSolution
from ..assembly import stage1_program, stage2_program
from ..closed_form import ClosedForm
from ..program import Program
from ..residuals import QPSolution
from ..solvers.base import SolverAdapter
from .base import Chain, QPFormulation, register_formulation


@register_formulation
class Strict(QPFormulation):
    """Lexicographic: J x = task when the limits allow it, else its least residual."""

    name: ClassVar[str] = Formulation.STRICT.value
    stage: ClassVar[Stage] = Stage.STAGE2

    def closed_form(self, problem: StepProblem, row_space: RowSpace) -> ClosedForm:
        u = problem.u.reshape(-1)
        cf = row_space.pinv(problem.task) + row_space.project(u) if problem.m else u.copy()
        return ClosedForm(cf.reshape(problem.n, 3), row_space.rank == problem.m)

    def solve(self, chain: Chain, problem: StepProblem, rows: DistanceRows,
              sol: StepSolution, x0: NDArray[np.float64] | None) -> QPSolution:
        opts = self.opts
        sol.stage = Stage.STAGE2
        prog2 = stage2_program(problem, rows, opts)
        try:
            return chain(lambda adapter: prog2, sol, x0)
        except SolveFailure:
            pass
        # the task is not attainable (or every solver failed): stage 1, then stage 2 on
        # the set of best-residual commands
        sol.events.append("stage 2 with J x = task failed: stage 1")
        sol.fallbacks = 0  # expected when the task is unattainable: not a solver failure
        sol.stage = Stage.STAGE1_2
        prog1 = stage1_program(problem, rows, opts)
        answer1 = chain(lambda adapter: prog1, sol, None)
        x1 = answer1.z[: prog1.nx]
        r1 = float(np.linalg.norm(problem.J @ x1 - problem.task))
        stage1 = (sol.solver, sol.iterations)

        def stage2_pinned(adapter: SolverAdapter) -> Program:
            if adapter.residual_cone:
                return stage2_program(problem, rows, opts, residual=r1 * (1 + 1e-9) + 1e-12)
            return stage2_program(problem, rows, opts, task=problem.J @ x1)

        try:
            return chain(stage2_pinned, sol, None)
        except SolveFailure:
            sol.events.append("stage 2 after stage 1 failed: stage 1 answer used")
            sol.solver, sol.iterations = stage1
            return QPSolution(np.concatenate([x1, answer1.z[prog1.nx + prog1.ne:]]), stage1[0])
