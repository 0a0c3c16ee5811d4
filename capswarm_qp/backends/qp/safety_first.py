"""Safety before the task: the least relaxation of the distance rows that the limits
allow, found before the formulation runs (``formulations/plants.md``, "Relaxed rows").

A row that cannot be met for sure (bound > floor) gets a slack s_k <= bound_k - floor_k
with the linear cost W s_k. Inside a program that also holds J x = task (strict stage 2)
or prices the task residual at w |e|^2 (weighted, w = 1e6), the task can buy slack: a
unit heading for an objective behind an obstacle under a rate limit kept its speed and
flew 0.60 m into the obstacle (measured: K_N = 0, d_safe = 0.05 m), although braking
inside the rate ball met the row at every step. So, when some row is relaxable, one
program first finds what the rows need whatever the task asks:

    min W sum(s) + eps |x|^2 + eps |s|^2   s.t.  J x - e = task (e free, no cost), C

and each relaxable row's slack is then capped at what that answer needed (plus the
solvers' tolerance): floor_k = bound_k - s0_k. Rows the limits can meet lose their slack
(they are hard rows again, so structure-exploiting solvers take them); the others keep
exactly the relaxation they cannot avoid. Rows with nothing to relax cost nothing extra.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ...enums import ProgramKind
from ...errors import SolveFailure
from ...geometry.distance import DistanceRows
from ...settings import QPOptions
from ...step.problem import StepProblem
from ..solution import StepSolution
from .assembly import assemble
from .formulations.base import Chain

#: slack left above the least relaxation [m/s]: the solvers' feasibility tolerance
MARGIN = 1e-7
#: a slack above this is a relaxed row, counted in ``relaxed`` and reported as a fault by
#: the run summary [m/s]; below it, the solvers' tolerance (1e-8 m of gap in a 0.01 s step)
RELAXED = 1e-6


def least_relaxation(chain: Chain, problem: StepProblem, rows: DistanceRows,
                     opts: QPOptions, sol: StepSolution) -> DistanceRows:
    """``rows`` with the floors of its relaxable rows raised to bound - s0 (see the module
    docstring); ``rows`` unchanged when no row is relaxable or when no solver answers
    (the formulation's own programs then decide, as before)."""
    relax = rows.relaxable()
    if relax.size == 0:
        return rows
    prog = assemble(problem, rows, ProgramKind.STAGE1, opts, problem.task,
                    (2.0 * opts.regularization, False), 0.0)
    probe = StepSolution(qdot=sol.qdot, rows=rows.count)
    try:
        answer = chain(lambda adapter: prog, probe, None)
    except SolveFailure:
        sol.events.append("least relaxation of the rows not found: rows relaxable as set")
        return rows
    x3 = answer.z[: prog.nx].reshape(problem.n, 3)
    need = np.maximum(rows.bound[relax] - rows.values(x3)[relax], 0.0)
    floor = rows.floors.copy()
    floor[relax] = np.maximum(floor[relax], rows.bound[relax] - need - MARGIN)
    return replace(rows, floor=floor)
