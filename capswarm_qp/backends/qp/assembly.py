"""Program assembly shared by every formulation: the cost vectors over z = [x, e, s], the
slacks of the rows that start inside d_safe, the pattern key.

Formulation document: ``formulations/qp.md`` (section "Variables and assembly"). The
builders of the built-in programs:

    strict, stage 2:   min |x - u|^2             s.t. J x = task (or |J x - task| <= r_1), C
    strict, stage 1:   min |e|^2 + eps |x|^2     s.t. J x - e = task, C
    weighted:          min w |e|^2 + |x - u|^2   s.t. J x - e = task, C

C: the speed balls, and the distance rows n . (x_i - x_j) >= b_k - s_k,
0 <= s_k <= max(b_k, 0), with the linear slack cost W sum(s) (so x = 0 is always
feasible: nobody is ever commanded deeper into a violation). In the objective, 1/2 z'
diag(p) z + q' z is twice the printed one (the minimiser is the same).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ...enums import ProgramKind
from ...geometry.distance import DistanceRows
from ...settings import QPOptions
from ...step.problem import StepProblem
from .program import Program


def assemble(problem: StepProblem, rows: DistanceRows, kind: ProgramKind, opts: QPOptions,
             task: NDArray[np.float64], x_cost: tuple[float, bool], e_cost: float,
             residual: float | None = None, weight: float | None = None) -> Program:
    """Common assembly of min 1/2 z' diag(p) z + q' z: ``x_cost = (p_x, track_u)`` (the
    Hessian of x, and whether q_x = -2 u), ``e_cost`` the Hessian of e (no e when the
    kind is stage 2), ``residual`` the stage-2 residual bound, ``weight`` recorded for
    structure-exploiting solvers."""
    n, m = problem.n, problem.m
    ne = 0 if kind == ProgramKind.STAGE2 else m
    relax = rows.relaxable()
    ns = relax.size
    prog = Program(kind=kind, J=problem.J, task=task, u=problem.u.reshape(-1), rows=rows,
                   relax=relax, ne=ne, x_hessian=float(x_cost[0]), track_u=bool(x_cost[1]),
                   e_hessian=float(e_cost), slack_hessian=2.0 * opts.regularization,
                   slack_cost=opts.slack_penalty, vmax=problem.max_speed, weight=weight)
    if problem.rate is not None:
        prog.rate_center, prog.rate_radius = problem.rate
    if residual is not None:
        prog.R, prog.r0, prog.r_max = problem.J, problem.task, float(residual)
    prog.key = (kind.value, residual is not None, problem.rate is not None, n, m, ns, rows.count,
                rows.i.tobytes(), rows.j.tobytes(), relax.tobytes())
    return prog


def stage2_program(problem: StepProblem, rows: DistanceRows, opts: QPOptions,
                   residual: float | None = None, task: NDArray[np.float64] | None = None
                   ) -> Program:
    """Strict stage 2: min |x - u|^2 s.t. J x = task, C.

    Args:
        residual: Replace J x = task by the cone |J x - task| <= ``residual`` [1/s]
            (after stage 1, on exact-cone solvers).
        task: Replace the right-hand side of J x = task (after stage 1, on QP-only
            solvers: J x = J x_1).
    """
    prog = assemble(problem, rows, ProgramKind.STAGE2, opts,
                    problem.task if task is None else task, (2.0, True), 0.0, residual)
    prog.after_stage1 = residual is not None or task is not None
    return prog


def stage1_program(problem: StepProblem, rows: DistanceRows, opts: QPOptions) -> Program:
    """Strict stage 1: min |e|^2 + eps |x|^2 s.t. J x - e = task, C (the least task
    residual the limits allow)."""
    return assemble(problem, rows, ProgramKind.STAGE1, opts, problem.task,
                    (2.0 * opts.regularization, False), 2.0)


def weighted_program(problem: StepProblem, rows: DistanceRows, opts: QPOptions) -> Program:
    """Weighted: min w |e|^2 + |x - u|^2 s.t. J x - e = task, C."""
    return assemble(problem, rows, ProgramKind.WEIGHTED, opts, problem.task, (2.0, True),
                    2.0 * opts.weight, weight=opts.weight)
