"""The exact speed-ball projection by dual semismooth Newton as a solver of the chain.

Formulation document: ``formulations/dual_newton.md``. It solves strict stage 2 and the
weighted program, with distance rows through an active-set loop, warm-started from the
previous step's multipliers. It declines (the chain goes on, no failure counted) stage 1
and the stage 2 that follows it, rows that start inside d_safe (they need slacks) and a
task the limits cannot meet (detected from the diverging multipliers).
"""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from ....enums import ProgramKind
from ....errors import SolveFailure
from ....settings import QPOptions
from ...balls import VelocitySets
from ..dual_newton import DualNewtonResult, solve_dual_newton, solve_dual_newton_rows
from ..program import Program
from ..residuals import QPSolution
from .base import Declined, SolverAdapter


class DualNewtonAdapter(SolverAdapter):
    """Semismooth Newton on the m-dimensional dual; exact balls, warm-started."""

    name = "dual-newton"
    module: ClassVar[str] = "numpy"
    exact_cones: ClassVar[bool] = True
    settable_tolerance: ClassVar[bool] = False  # stops at |grad| <= 1e-12 (relative)
    reached_tolerance: ClassVar[float | None] = 1e-12
    time_limit: ClassVar[bool] = True  # checked before every Newton step
    warm_start: ClassVar[bool] = True
    inside_balls: ClassVar[bool] = True
    kinds: ClassVar[frozenset[ProgramKind]] = frozenset({ProgramKind.STAGE2,
                                                        ProgramKind.WEIGHTED})

    def __init__(self, opts: QPOptions, n: int) -> None:
        super().__init__(opts, n)
        #: the last answer's multipliers ``(m,)``, the next solve's warm start (None:
        #: a cold start); a batch hands each swarm's over between its steps
        self.multipliers: NDArray[np.float64] | None = None

    def accepts(self, prog: Program) -> str | None:
        why = super().accepts(prog)
        if why is None and prog.ns:
            why = "rows the limits cannot meet for sure need slacks"
        if why is None and prog.after_stage1:
            why = "stage 2 after stage 1 goes to a solver with a residual cone"
        if why is None and not self._models(prog):
            why = "program costs differ from |x - u|^2 (+ w |e|^2)"
        return why

    @staticmethod
    def _models(prog: Program) -> bool:
        """Whether the program's costs are those the dual solves (accepted by structure,
        not by name): 1/2 z' diag(p) z + q' z with p_x = 2, q_x = -2 u, p_e = 2 w."""
        if not (prog.x_hessian == 2.0 and prog.track_u):
            return False
        return prog.ne == 0 or (prog.weight is not None
                                and prog.e_hessian == 2.0 * prog.weight)

    def reset(self) -> None:
        self.multipliers = None

    def _projection(self, prog: Program, sets: VelocitySets | None, deadline: float | None
                    ) -> DualNewtonResult:
        """The Newton solve of a program without rows (a hook: a batched step hands over
        the answer it already has, ``backends/qp/batch.py``)."""
        return solve_dual_newton(prog.J, prog.task, prog.u, prog.vmax, lam0=self.multipliers,
                                 weight=prog.weight, sets=sets, deadline=deadline)

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> QPSolution:
        weight = prog.weight
        sets = prog.sets if prog.rate_center is not None else None
        events: list[str] = []
        limit = self.opts.time_limit
        deadline = None if limit is None else time.perf_counter() + limit
        try:
            res: DualNewtonResult
            if prog.rows.count:
                rr = solve_dual_newton_rows(prog.J, prog.task, prog.u, prog.vmax, prog.rows,
                                            lam0=self.multipliers, weight=weight, sets=sets,
                                            deadline=deadline)
                res = rr.result
                if not rr.converged:
                    self.multipliers = None
                    _check_deadline(deadline, limit)
                    raise Declined(f"active set on {prog.rows.count} rows did not settle in "
                                   f"{rr.outer} rounds")
                events.append(f"dual-newton: {rr.active.size} of {prog.rows.count} rows "
                              f"active ({rr.outer} rounds)")
                res.lam = res.lam[: prog.J.shape[0]]
            else:
                res = self._projection(prog, sets, deadline)
        except SolveFailure:
            raise
        except Exception as exc:  # never let a numerical failure escape the step
            self.multipliers = None
            raise SolveFailure(f"raised {type(exc).__name__}: {exc}") from None
        if res.infeasible:
            self.multipliers = None
            raise Declined(f"task unattainable under the limits after {res.iterations} steps")
        if not (res.converged and np.all(np.isfinite(res.x))):
            self.multipliers = None
            _check_deadline(deadline, limit)
            raise SolveFailure(f"no convergence after {res.iterations} steps")
        self.multipliers = res.lam
        x = res.x.reshape(-1)
        z = x if prog.ne == 0 else np.concatenate([x, prog.J @ x - prog.task])
        return QPSolution(z, self.name, iterations=res.iterations, events=events)


def _check_deadline(deadline: float | None, limit: float | None) -> None:
    """Raise SolveFailure when an unconverged answer is due to the time limit."""
    if deadline is not None and time.perf_counter() > deadline:
        raise SolveFailure(f"time limit of {limit:g} s reached")
