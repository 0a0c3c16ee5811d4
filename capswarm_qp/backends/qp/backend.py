"""The qp backend: the closed-form shortcut, then the solver chain, then the strict stages.

Formulation document: ``formulations/qp.md``.

Per step:

1. the formulation's closed form (:mod:`.closed_form`); when it meets every constraint it
   is the provable optimum and no solver runs (``stage = closed_form``);
2. the formulation (:mod:`.formulations`, by name) sends its programs down the solver
   chain (``opts.solver`` then ``opts.fallback``): each adapter either declines (outside
   its scope), fails, or answers; every answer is checked by :func:`.residuals.check`
   (strict: when J x = task cannot be met, stage 1 finds the least task residual the
   limits allow and stage 2 runs again on the set of best-residual commands);
3. when the chain has nothing left: the paper's law with the radial clip, kept on the
   distance rows (:mod:`.row_fallback`): as it is when it meets them
   (``stage = fallback_pinv``), else scaled down per group of linked units
   (``fallback_scaled``), zero velocity as the last resort (``fallback_stop``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ...enums import Stage, Status
from ...errors import OptionError, SolveFailure
from ...geometry.distance import DistanceRows
from ...settings import ControllerSettings, QPOptions
from ...step.limits.distance import implied_rows_left_out
from ...step.problem import StepProblem
from ..pinv import clip_sets, solve_pinv
from ..row_space import RowSpace
from ..solution import StepSolution
from .closed_form import meets_constraints
from .formulations import FORMULATIONS, QPFormulation
from .program import Program
from .residuals import QPSolution, check
from .row_fallback import keep_rows
from .safety_first import RELAXED, least_relaxation
from .solvers import Declined, SolverAdapter, make_chain


class QPBackend:
    """Solves step problems as optimisation problems (see the module docstring).

    Args:
        n: Number of units.
        settings: Controller settings (rcond of the closed form, the pinv fallback).
        opts: The qp options.
        first: An adapter to use in place of the chain's first (of the same solver), e.g.
            a batch's, which hands over the answers it already has.

    Raises:
        OptionError: unknown formulation or solver, or an option a solver cannot honour.
    """

    def __init__(self, n: int, settings: ControllerSettings, opts: QPOptions,
                 first: SolverAdapter | None = None) -> None:
        if opts.formulation not in FORMULATIONS:
            raise OptionError(f"unknown formulation {opts.formulation!r} (expected one of: "
                              f"{', '.join(FORMULATIONS)})")
        self.n = n
        self.settings = settings
        self.opts = opts
        self.formulation: QPFormulation = FORMULATIONS[opts.formulation](opts)
        self.chain: list[SolverAdapter] = make_chain(opts, n)
        if first is not None:  # an adapter in place of the chain's first (a batch's)
            if first.name != self.chain[0].name:
                raise OptionError(f"the first solver given is {first.name!r}, the options "
                                  f"ask {self.chain[0].name!r}")
            self.chain[0] = first
        #: the previous answer z, the next step's warm start (None: none)
        self.last: NDArray[np.float64] | None = None
        self._inside_balls = False

    # -- one program down the chain ------------------------------------------------
    def _solve(self, prog_for: Callable[[SolverAdapter], Program], sol: StepSolution,
               x0: NDArray[np.float64] | None) -> QPSolution:
        """The first adapter's checked answer; records declines and failures."""
        failures = 0
        for adapter in self.chain:
            prog = prog_for(adapter)
            why = adapter.accepts(prog)
            if why is not None:
                sol.events.append(f"{adapter.name}: {why}")
                continue
            try:
                answer = adapter.solve(prog, x0)
                check(prog, answer, self.opts.check_tolerance)
            except Declined as exc:
                sol.events.append(f"{adapter.name}: {exc}")
                continue
            except SolveFailure as exc:
                failures += 1
                sol.events.append(f"{adapter.name}: {exc}")
                sol.fallbacks = max(sol.fallbacks, failures)
                continue
            except Exception as exc:  # a solver that raises anything at all
                failures += 1
                sol.events.append(f"{adapter.name} raised {type(exc).__name__}: {exc}")
                sol.fallbacks = max(sol.fallbacks, failures)
                continue
            sol.solver = adapter.name
            sol.iterations = answer.iterations
            sol.events.extend(answer.events)
            self._inside_balls = adapter.inside_balls
            return answer
        raise SolveFailure("; ".join(sol.events))

    # -- the step ------------------------------------------------------------------
    def solve(self, problem: StepProblem, rows: DistanceRows | None = None) -> StepSolution:
        """Solve one step with the problem's distance rows (or ``rows``); never raises for
        a numerical failure (see the module docstring)."""
        opts = self.opts
        n = problem.n
        if rows is None:
            rows = problem.rows if problem.rows is not None else DistanceRows.empty()
        if not opts.distance_constraints:
            rows = DistanceRows.empty()
        # the step's rows (counted in ``rows``, and the fallback's: its command may leave
        # the rate balls); the programs leave out those the rate balls imply
        every_row = rows
        sol = StepSolution(qdot=np.zeros((n, 3)), rows=rows.count)
        if problem.rate is not None and rows.count and rows.floor is not None:
            # the floor is n . (c_i - c_j) of these balls' centres (DistanceLimit.compute);
            # rows given without one prove nothing about the balls
            rows = implied_rows_left_out(rows, problem.rate[1])
        row_space = RowSpace(problem.J, self.settings.rcond)
        sol.rank, sol.inverse = row_space.rank, row_space.method
        u = problem.u.reshape(-1)
        unorm = float(np.linalg.norm(u))
        sol.null_ratio = (float(np.linalg.norm(row_space.project(u)) / unorm) if unorm > 0
                          else 1.0)

        cf = self.formulation.closed_form(problem, row_space)
        if cf.note:
            sol.events.append(cf.note)
        if (opts.closed_form_shortcut and cf.exact_task
                and meets_constraints(cf.qdot, problem.sets, rows)):
            sol.qdot, sol.stage, sol.solver = cf.qdot, Stage.CLOSED_FORM, "closed_form"
            sol.task_residual = float(np.linalg.norm(problem.J @ cf.qdot.reshape(-1)
                                                     - problem.task))
            self.last = None
            return sol

        self._inside_balls = False
        try:
            rows = least_relaxation(self._solve, problem, rows, opts, sol)
            answer = self.formulation.solve(self._solve, problem, rows, sol, self.last)
        except SolveFailure:
            return self._fallback(problem, sol, every_row)
        z = answer.z
        x3 = z[: 3 * n].reshape(n, 3)
        sol.task_residual = answer.residuals.task
        if not self._inside_balls:
            # remove the solver's tolerance-level cone excess (<= check_tolerance)
            clipped, over = clip_sets(x3, problem.sets)
            sol.clipped = bool(over.any())
            sol.clip_correction = float(np.linalg.norm(clipped - x3, axis=1).max(initial=0.0))
            x3 = clipped
            if over.any():
                sol.task_residual = float(np.linalg.norm(problem.J @ x3.reshape(-1)
                                                         - problem.task))
        sol.qdot = x3
        relax = rows.relaxable()
        if relax.size:
            slack = np.maximum(rows.bound[relax] - rows.values(x3)[relax], 0.0)
            sol.relaxed = int((slack > RELAXED).sum())
            sol.max_relaxation = float(slack.max(initial=0.0))
        self.last = z
        return sol

    def _fallback(self, problem: StepProblem, sol: StepSolution, rows: DistanceRows
                  ) -> StepSolution:
        """Every solver of the chain failed: the paper's law with the radial clip, kept on
        the distance rows (:func:`.row_fallback.keep_rows`)."""
        fb = solve_pinv(problem, self.settings)
        kept = keep_rows(fb.qdot, rows)
        fb.qdot = kept.qdot
        fb.events = sol.events + ["fallback: pinv law with radial clip"]
        fb.stage = Stage.FALLBACK_PINV
        if kept.stopped:
            fb.stage = Stage.FALLBACK_STOP
            fb.events.append("fallback: the scaled command failed its check: zero velocity")
        elif kept.scaled:
            fb.stage = Stage.FALLBACK_SCALED
            fb.events.append(f"fallback: {kept.scaled} units slowed down to meet the "
                             f"distance rows")
        if kept.stopped or kept.scaled:
            fb.task_residual = float(np.linalg.norm(problem.J @ fb.qdot.reshape(-1)
                                                    - problem.task))
        fb.relaxed, fb.max_relaxation = kept.unmet, kept.shortfall
        fb.solver, fb.rows = "pinv", rows.count
        fb.fallbacks = len(self.chain) + 1
        fb.status = Status.FALLBACK if fb.status == Status.OK else Status.FALLBACK_NONFINITE
        self.last = None
        for adapter in self.chain:
            adapter.reset()
        return fb
