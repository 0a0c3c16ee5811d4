"""The qp backend for B swarms of one shape at once: :class:`BatchQP`.

Formulation documents: ``formulations/qp.md`` (closed-form shortcut, residual checks) and
``formulations/dual_newton.md`` (section "In a batch"). With the default qp options
(strict formulation, dual-newton first in the chain, no time limit), each step of the
batch, for every swarm at once:

1. the closed form x* = J^+ task + N u (eq. 9), the answer wherever J has full row rank
   and x* lies in every velocity set (``stage = closed_form``, as
   :func:`.closed_form.meets_constraints` decides it);
2. for the other swarms, strict stage 2

       min |x - u|^2   s.t.  J x = task,  |x_i| <= r_i  (and |x_i - c_i| <= s_i)

   by the batched dual Newton method (``solve_dual_newton_batch``: the m x m dual
   systems of all of them together), warm-started from each swarm's own multipliers,
   each answer refused as its adapter and :func:`.residuals.check` refuse one
   (``stage = stage2``);
3. every swarm whose step needs anything else gets that step from its own
   :class:`~capswarm_qp.backends.qp.backend.QPBackend` on its own step problem (a loop
   over those swarms only, the exception path): distance rows within the detection range
   (the active-set loop, slacks, the least relaxation), a task the limits cannot meet
   (dual-newton declines: Clarabel, strict stages 1 + 2), no convergence, a failed check,
   the row fallback. Its warm start (the dual-newton multipliers, the previous answer)
   is handed over before and taken back after, so that each swarm's sequence of solves
   is the one :func:`~capswarm_qp.simulate` runs for it alone.

A swarm whose own step raises holds position for that step (zero command, ``converged``
False, ``stage = fallback_stop``) and the fault is listed in its faults; the others go on.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ...enums import Formulation, Stage
from ...errors import CapswarmError
from ...settings import ControllerSettings, QPOptions
from ...step.builder import StepBuilder
from ...step.plant_model import PlantModel
from ...step.problem import StepProblem
from ..balls import VelocitySets
from ..row_space import RowSpace
from .backend import QPBackend
from .batch_rows import RowScreen
from .dual_newton import DualNewtonResult
from .dual_newton.batch import solve_dual_newton_batch
from .program import Program
from .solvers import canonical_name
from .solvers.dual_newton_ import DualNewtonAdapter

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...step.batch import BatchBuilder

#: Errors of a step's numerics that isolate one swarm instead of ending the batch.
STEP_ERRORS = (np.linalg.LinAlgError, FloatingPointError, ValueError, ArithmeticError,
               CapswarmError)
#: The per-step diagnostics a batched qp step fills, keyed as ``DIAGNOSTIC_FIELDS``.
FIELDS = ("iterations", "converged", "task_residual", "null_ratio", "promoted", "rank",
          "clipped", "clip_correction", "stage", "rows", "relaxed", "max_relaxation",
          "fallbacks")


class HandedOver(DualNewtonAdapter):
    """dual-newton in a swarm's own backend: the step's Newton solve without rows is the
    answer the batched kernel already gave for that swarm (:attr:`answer`, used once),
    so that a refused answer is not computed twice."""

    def __init__(self, opts: QPOptions, n: int) -> None:
        super().__init__(opts, n)
        self.answer: DualNewtonResult | None = None

    def _projection(self, prog: Program, sets: VelocitySets | None, deadline: float | None
                    ) -> DualNewtonResult:
        answer, self.answer = self.answer, None
        if answer is not None and not prog.after_stage1 and prog.R is None:
            return answer
        return super()._projection(prog, sets, deadline)


def batchable(opts: QPOptions) -> bool:
    """Whether runs with these qp options can be stepped as a batch: the strict
    formulation with dual-newton first in the chain and no time limit (a per-solve
    deadline has no batched meaning)."""
    return (opts.formulation == Formulation.STRICT.value
            and canonical_name(opts.solver) == DualNewtonAdapter.name
            and opts.time_limit is None)


class BatchQP:
    """The qp steps of a batch built by a :class:`~capswarm_qp.step.batch.BatchBuilder`.

    Args:
        scenarios: The B scenarios (one shape).
        settings: Each scenario's controller settings.
        opts: The qp options (shared; :func:`batchable`).
        builder: The batch's step builder (objectives, obstacles, candidate pairs).
        dt: The closed loop's time step [s].

    Raises:
        ScenarioError: distance-row settings with which the rows cannot hold (as the
            scenario's own run refuses them).
    """

    def __init__(self, scenarios: Sequence[Scenario], settings: Sequence[ControllerSettings],
                 opts: QPOptions, builder: BatchBuilder, dt: float) -> None:
        self.scenarios, self.settings, self.opts = list(scenarios), list(settings), opts
        self.builder, self.dt = builder, float(dt)
        B, n, m = builder.B, builder.n, builder.m
        self.rcond = float(builder.settings.rcond)
        #: each swarm's warm start: dual-newton multipliers (zeros = none, the same
        #: start) and the backend's previous answer z
        self.lam = np.zeros((B, m))
        self.last = np.zeros((B, 3 * n))
        self.has_last = np.zeros(B, dtype=bool)
        self._alone: dict[int, tuple[StepBuilder, QPBackend]] = {}
        #: the batched kernel's refused answers of this step, by swarm
        self._answers: dict[int, DualNewtonResult] = {}
        self.rows = bool(opts.distance_constraints)
        self.screen = RowScreen(self.scenarios, self.settings, builder, dt, self.rows)

    def _plant(self, b: int) -> PlantModel:
        sc = self.scenarios[b]
        return PlantModel("single_integrator", self.dt, sc.max_acceleration, sc.max_speed)

    def step(self, problem: StepProblem, velocity: NDArray[np.float64],
             reference: NDArray[np.float64], step: int, faults: list[list[dict[str, Any]]]
             ) -> tuple[NDArray[np.float64], dict[str, NDArray[Any]]]:
        """The commands ``(B, n, 3)`` [m/s] and the per-step diagnostics ``(B,)`` of one
        batched step (``velocity``: the plant's, ``reference``: the previous commands,
        both ``(B, n, 3)``; faults of the swarms whose own step raised are appended to
        ``faults[b]``)."""
        B, n = problem.u.shape[0], problem.n
        diag: dict[str, NDArray[Any]] = {
            "iterations": np.zeros(B, dtype=np.int32), "converged": np.ones(B, dtype=bool),
            "task_residual": np.zeros(B), "null_ratio": np.ones(B),
            "promoted": np.zeros(B, dtype=np.int32), "rank": np.zeros(B, dtype=np.int32),
            "clipped": np.zeros(B, dtype=bool), "clip_correction": np.zeros(B),
            "stage": np.zeros(B, dtype=np.int8),
            "rows": np.zeros(B, dtype=np.int32), "relaxed": np.zeros(B, dtype=np.int32),
            "max_relaxation": np.zeros(B), "fallbacks": np.zeros(B, dtype=np.int8)}
        qdot = np.zeros((B, n, 3))
        try:
            alone = self._batched(problem, qdot, diag, step, faults)
        except STEP_ERRORS:  # the batched arithmetic raised: every swarm on its own
            alone = np.ones(B, dtype=bool)
        for b in np.flatnonzero(alone):  # the exception path: these swarms only
            self._solve_alone(int(b), problem, velocity, reference, qdot, diag, step, faults)
        return qdot, diag

    def _batched(self, problem: StepProblem, qdot: NDArray[np.float64],
                 diag: dict[str, NDArray[Any]], step: int,
                 faults: list[list[dict[str, Any]]]) -> NDArray[np.bool_]:
        """The closed forms and the batched dual-newton answers into ``qdot`` and
        ``diag``; the mask ``(B,)`` of the swarms that need their own step."""
        B, n, m = problem.u.shape[0], problem.n, problem.m
        J, task = problem.J, problem.task
        u = problem.u.reshape(B, 3 * n)
        rs = RowSpace(J, self.rcond)
        Nu = rs.project(u)
        unorm = np.sqrt(np.einsum("bj,bj->b", u, u))
        with np.errstate(divide="ignore", invalid="ignore"):
            diag["null_ratio"][:] = np.where(
                unorm > 0, np.sqrt(np.einsum("bj,bj->b", Nu, Nu)) / unorm, 1.0)
        diag["rank"][:] = rs.ranks
        alone = self.screen.near(problem.positions)
        sets = problem.sets
        if self.opts.closed_form_shortcut:
            cf = (rs.pinv(task) + Nu if m else u.copy()).reshape(B, n, 3)
            short = np.flatnonzero((rs.ranks == m) & meets_sets(cf, sets) & ~alone)
            if short.size:
                x = cf[short]
                qdot[short] = x
                diag["stage"][short] = Stage.CLOSED_FORM.code
                diag["task_residual"][short] = _task_residual(J[short], x, task[short])
                self.has_last[short] = False
        else:
            short = np.zeros(0, dtype=np.intp)
        todo = ~alone
        todo[short] = False
        rest = np.flatnonzero(todo)
        if rest.size:
            alone |= self._newton(problem, rest, qdot, diag, step, faults)
        return alone

    def _newton(self, problem: StepProblem, rest: NDArray[np.intp],
                qdot: NDArray[np.float64], diag: dict[str, NDArray[Any]], step: int,
                faults: list[list[dict[str, Any]]]) -> NDArray[np.bool_]:
        """Strict stage 2 by the batched dual Newton method for the swarms ``rest``; the
        mask ``(B,)`` of those that need their own step."""
        B, n = problem.u.shape[0], problem.n
        out = np.zeros(B, dtype=bool)
        J, task, u = problem.J[rest], problem.task[rest], problem.u[rest]
        sets = _take_sets(problem.sets, rest)
        faulty = None
        try:
            res = solve_dual_newton_batch(J, task, u, sets, lam0=self.lam[rest])
            x, lam, it = res.x, res.lam, res.iterations
            conv, infeasible, residual = res.converged, res.infeasible, res.residual
        except STEP_ERRORS:  # isolate the swarm(s) that raise alone
            x, lam = np.zeros((rest.size, n, 3)), np.zeros((rest.size, problem.m))
            it, residual = np.zeros(rest.size, dtype=np.intp), np.zeros(rest.size)
            conv, infeasible = np.zeros(rest.size, dtype=bool), np.zeros(rest.size, dtype=bool)
            faulty = np.zeros(rest.size, dtype=bool)
            for k, b in enumerate(rest):  # only after a fault
                one = np.array([k])
                try:
                    r1 = solve_dual_newton_batch(J[one], task[one], u[one],
                                                 _take_sets(sets, one), lam0=self.lam[[b]])
                except STEP_ERRORS as exc:
                    faults[b].append({"step": step, "time": problem.time,
                                      "error": f"{type(exc).__name__}: {exc}"})
                    faulty[k] = True
                    continue
                x[k], lam[k], it[k] = r1.x[0], r1.lam[0], r1.iterations[0]
                conv[k], infeasible[k] = r1.converged[0], r1.infeasible[0]
                residual[k] = r1.residual[0]
        ok = conv & ~infeasible
        flat = x.reshape(rest.size, 3 * n)
        ok &= np.isfinite(flat).all(axis=1)
        # residuals.check of the stage-2 program (no rows, no slacks, z = x)
        tol = self.opts.check_tolerance
        with np.errstate(invalid="ignore", over="ignore"):
            err = np.einsum("bmj,bj->bm", J, flat) - task
            equality = np.abs(err).max(axis=1, initial=0.0)
            ok &= ~(equality > tol * np.maximum(1.0, np.abs(task).max(axis=1, initial=0.0)))
            ok &= ~(_excess(x, sets) > tol)
        good = rest[ok]
        qdot[good] = x[ok]
        diag["stage"][good] = Stage.STAGE2.code
        diag["iterations"][good] = it[ok]
        diag["task_residual"][good] = np.sqrt(np.einsum("bm,bm->b", err[ok], err[ok]))
        self.lam[good] = lam[ok]
        self.last[good] = flat[ok]
        self.has_last[good] = True
        refused = np.flatnonzero(~ok)
        out[rest[refused]] = True
        for j in refused:  # the exception path: hand the answers over
            if faulty is None or not faulty[j]:
                self._answers[int(rest[j])] = DualNewtonResult(
                    x=x[j], lam=lam[j], iterations=int(it[j]), converged=bool(conv[j]),
                    infeasible=bool(infeasible[j]), residual=float(residual[j]))
        return out

    def _own(self, b: int) -> tuple[StepBuilder, QPBackend]:
        """Swarm b's own step builder and backend (made on first use)."""
        if b not in self._alone:
            sc, st = self.scenarios[b], self.settings[b]
            backend = QPBackend(sc.n_units, st, self.opts,
                                first=HandedOver(self.opts, sc.n_units))
            self._alone[b] = (StepBuilder(sc, st, distance_rows=self.rows, dt=self.dt,
                                          plant=self._plant(b)), backend)
        return self._alone[b]

    def _solve_alone(self, b: int, problem: StepProblem, velocity: NDArray[np.float64],
                     reference: NDArray[np.float64], qdot: NDArray[np.float64],
                     diag: dict[str, NDArray[Any]], step: int,
                     faults: list[list[dict[str, Any]]]) -> None:
        """Swarm b's step as :func:`~capswarm_qp.simulate` runs it alone, with its warm
        start handed over and taken back."""
        builder, backend = self._own(b)
        adapter = backend.chain[0]
        assert isinstance(adapter, HandedOver)
        adapter.answer = self._answers.pop(b, None)
        adapter.multipliers = self.lam[b].copy()
        backend.last = self.last[b].copy() if self.has_last[b] else None
        try:
            one = builder.build(problem.positions[b], problem.time, reference[b], velocity[b])
            sol = backend.solve(one)
        except STEP_ERRORS as exc:
            adapter.answer = None
            faults[b].append({"step": step, "time": problem.time,
                              "error": f"{type(exc).__name__}: {exc}"})
            qdot[b] = 0.0
            for name in FIELDS:
                diag[name][b] = 0
            diag["converged"][b] = False
            diag["stage"][b] = Stage.FALLBACK_STOP.code
            self.lam[b] = 0.0
            self.has_last[b] = False
            return
        adapter.answer = None  # unused when the swarm's own closed form was taken
        self.lam[b] = 0.0 if adapter.multipliers is None else adapter.multipliers
        self.has_last[b] = backend.last is not None
        if backend.last is not None:
            self.last[b] = backend.last[: 3 * problem.n]
        qdot[b] = sol.qdot
        record = sol.record()
        for name in FIELDS:
            diag[name][b] = record[name]


def meets_sets(x: NDArray[np.float64], sets: VelocitySets) -> NDArray[np.bool_]:
    """Per swarm, whether ``x`` ``(B, n, 3)`` is finite and inside every velocity set
    (:func:`.closed_form.meets_constraints` without rows, for a batch) ``(B,)``."""
    ok = np.isfinite(x).all(axis=(1, 2))
    with np.errstate(invalid="ignore"):
        ok &= (np.sqrt(np.einsum("bna,bna->bn", x, x)) <= sets.radius).all(axis=1)
        if sets.center is not None and sets.rate is not None:
            w = x - sets.center
            ok &= (np.sqrt(np.einsum("bna,bna->bn", w, w)) <= sets.rate).all(axis=1)
    return np.asarray(ok, dtype=bool)


def _excess(x: NDArray[np.float64], sets: VelocitySets) -> NDArray[np.float64]:
    """The cone residual of :func:`.residuals.measure` per swarm, max_i |x_i| / r_i - 1
    (and |x_i - c_i| / s_i - 1 with rate limits) ``(B,)``."""
    out = (np.sqrt(np.einsum("bna,bna->bn", x, x)) / sets.radius).max(axis=1) - 1.0
    if sets.center is not None and sets.rate is not None:
        w = x - sets.center
        rate = (np.sqrt(np.einsum("bna,bna->bn", w, w))
                / np.maximum(sets.rate, 1e-300)).max(axis=1) - 1.0
        out = np.maximum(out, rate)
    return out


def _take_sets(sets: VelocitySets, index: NDArray[np.intp]) -> VelocitySets:
    if sets.center is None or sets.rate is None:
        return VelocitySets(sets.radius[index])
    return VelocitySets(sets.radius[index], sets.center[index], sets.rate[index])


def _task_residual(J: NDArray[np.float64], x: NDArray[np.float64],
                   task: NDArray[np.float64]) -> NDArray[np.float64]:
    """|J x - task| per swarm ``(B,)`` [1/s]."""
    err = np.einsum("bmj,bj->bm", J, x.reshape(x.shape[0], -1)) - task
    return np.sqrt(np.einsum("bm,bm->b", err, err))
