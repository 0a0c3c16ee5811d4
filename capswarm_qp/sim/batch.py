"""Many closed loops at once: :func:`simulate_batch`.

Scenarios that share a shape (:func:`~capswarm_qp.step.batch.batch_key`: number of
units, objectives and cylinders, structural settings, dt and run length) are stepped
together: one :class:`~capswarm_qp.step.batch.BatchBuilder` step and one
:func:`~capswarm_qp.backends.pinv.solve_pinv_batch` solve per time step for the whole
batch (backend ``"pinv"``), or one :class:`~capswarm_qp.backends.qp.batch.BatchQP` step
(backend ``"qp"`` with the strict formulation, dual-newton first and no time limit: the
closed-form shortcut and the batched dual Newton method for all swarms, each swarm's own
:class:`~capswarm_qp.backends.qp.backend.QPBackend` for a step that needs distance rows
or Clarabel; ``formulations/dual_newton.md``, "In a batch"), then the ideal single
integrator p+ = p + dt qdot for every swarm. Each returned
:class:`Result` equals what :func:`~capswarm_qp.simulate` gives for that scenario alone
(trajectories, coverage, per-step diagnostics; ``build_time`` and ``solve_time`` are the
batch's wall times divided by B). Scenarios that cannot be batched (another backend,
plant or obstacle shape, modalities, time-varying desired values, other qp options, or a
registered secondary field or limit that the batched step does not implement) run one by
one through :func:`~capswarm_qp.simulate` (their ``meta`` has no ``"batch"``).

A step whose batched solve raises is solved swarm by swarm; a swarm whose own solve
raises holds position for that step (zero command, ``converged`` False) and the fault is
listed in its ``meta["faults"]``; the other swarms go on unchanged.

Memory: the working arrays of a batch step grow as B (n m + n^2) (:func:`batch_bytes`);
groups beyond ``max_bytes`` are split. The trajectories are written straight into the
results' arrays (one block per batch, each result a contiguous view of it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ..backends.pinv import BatchSolution, WarmStart, solve_pinv_batch
from ..backends.qp.batch import BatchQP
from ..backends.qp.batch import batchable as qp_batchable
from ..backends.solution import DIAGNOSTIC_FIELDS
from ..enums import Backend, Stage
from ..errors import OptionError
from ..scenario.record import Scenario
from ..settings import ControllerSettings, QPOptions
from ..step.batch import BatchBuilder, batch_key, take
from .controller import split_options
from .result import Result
from .simulate import MAX_RESULT_BYTES, result_bytes, run_length, simulate, versions

#: Working memory a batch may use [bytes]; larger batches are split.
MAX_BATCH_BYTES = 256e6
#: Errors of a step's numerics that isolate the swarms instead of ending the batch.
STEP_ERRORS = (np.linalg.LinAlgError, FloatingPointError, ValueError, ArithmeticError)


def batch_bytes(n: int, m: int, c: int) -> float:
    """Working memory of one swarm in a batch step [bytes] (estimate, generous):
    coverage and Jacobian O(n m), pairs O(n^2), obstacles and shadows O(n m c)."""
    return 8.0 * (40.0 * n * m + 12.0 * n * n + 60.0 * n + 30.0 * n * m * max(c, 1)
                  + 4.0 * m * m) + 512.0


def simulate_batch(scenarios: Sequence[Scenario], backend: str = "pinv", *,
                   duration: float | None = None, dt: float | None = None,
                   max_bytes: float = MAX_BATCH_BYTES, **options: Any) -> list[Result]:
    """Run the closed loop of every scenario, batching those of one shape.

    Args:
        scenarios: The scenarios (any mix of shapes).
        backend: ``"pinv"``, or ``"qp"`` (batched with the strict formulation,
            dual-newton first in the chain and no time limit, the defaults; other qp
            options run one by one).
        duration: Override of every scenario's run length [s] (as :func:`~capswarm_qp.simulate`).
        dt: Override of every scenario's time step [s].
        max_bytes: Working-memory budget of one batch [bytes]; larger groups are split.
        **options: Backend options, the same for every scenario.

    Returns:
        One :class:`Result` per scenario, in order.

    Raises:
        OptionError: invalid scenarios, options, run lengths or memory budget, or results
            that together would exceed :data:`~capswarm_qp.sim.simulate.MAX_RESULT_BYTES`
            (before anything runs).
    """
    scenarios = _scenario_list(scenarios)
    if (isinstance(max_bytes, bool) or not isinstance(max_bytes, int | float)
            or not math.isfinite(max_bytes) or max_bytes <= 0):
        raise OptionError(f"max_bytes: expected a finite number of bytes > 0, got "
                          f"{max_bytes!r}")
    plans = [_plan(sc, backend, duration, dt, options)  # checks every scenario first
             for sc in scenarios]
    total = sum(result_bytes(sc, steps) for sc, (*_r, steps) in zip(scenarios, plans,
                                                                     strict=True))
    if total > MAX_RESULT_BYTES:
        raise OptionError(f"scenarios: {len(scenarios)} runs would hold {total / 1e9:.3g} GB "
                          f"of results together (limit {MAX_RESULT_BYTES / 1e9:g} GB): run "
                          f"them in smaller calls, shorten them or enlarge dt")
    results: list[Result | None] = [None] * len(scenarios)
    groups: dict[Any, list[int]] = {}
    for i, (key, *_rest) in enumerate(plans):
        if key is None:
            results[i] = simulate(scenarios[i], backend, duration=duration, dt=dt, **options)
        else:
            groups.setdefault(key, []).append(i)
    for members in groups.values():
        sc0 = scenarios[members[0]]
        size = max(1, int(max_bytes // batch_bytes(sc0.n_units, sc0.n_objectives,
                                                   sc0.obstacles.count)))
        for start in range(0, len(members), size):
            chunk = members[start:start + size]
            _, _, step_dt, length, steps = plans[chunk[0]]
            out = _run_batch([scenarios[i] for i in chunk], [plans[i][1] for i in chunk],
                             step_dt, length, steps, backend, options)
            for i, res in zip(chunk, out, strict=True):
                results[i] = res
    assert all(r is not None for r in results)
    return [r for r in results if r is not None]


def _scenario_list(scenarios: Any) -> list[Scenario]:
    """``scenarios`` as a list, each checked to be a :class:`Scenario`."""
    if isinstance(scenarios, str | bytes | Scenario) or not isinstance(scenarios, Iterable):
        raise OptionError(f"scenarios: expected a sequence of Scenario, got "
                          f"{type(scenarios).__name__}")
    out = list(scenarios)
    for i, sc in enumerate(out):
        if not isinstance(sc, Scenario):
            raise OptionError(f"scenarios[{i}]: expected a Scenario, got {type(sc).__name__}")
    return out


def _key(sc: Scenario, settings: ControllerSettings, own: Any, backend: str, dt: float,
         steps: int) -> tuple[Any, ...] | None:
    """The batch key of a run (None: it runs alone): the shape's, and for the qp
    backend its options (batched only when :func:`~capswarm_qp.backends.qp.batch.
    batchable`)."""
    if backend == Backend.QP and not qp_batchable(own):
        return None
    key = batch_key(sc, settings, dt, steps, sc.dynamics.model)
    return None if key is None else (backend, own, *key)


def _plan(sc: Scenario, backend: str, duration: float | None, dt: float | None,
          options: dict[str, Any]) -> tuple[Any, ControllerSettings, float, float, int]:
    """The run's batch key (None: runs alone), settings, dt, duration and steps."""
    step_dt, length, steps = run_length(sc, duration, dt)
    settings, own = split_options(backend, options, sc.controller)
    return _key(sc, settings, own, backend, step_dt, steps), settings, step_dt, length, steps


def batch_group(scenario: Scenario, backend: str = "pinv", *, duration: float | None = None,
                dt: float | None = None, **options: Any) -> tuple[Any, ...] | None:
    """What :func:`simulate_batch` groups runs by: runs with equal (not None) values are
    stepped as one batch when they go into one call with the same backend, duration,
    dt and options; None: the run goes through :func:`~capswarm_qp.simulate` alone.

    Raises:
        OptionError: invalid options or run length.
    """
    key = _plan(scenario, backend, duration, dt, options)[0]
    return None if key is None else tuple(key)


def _solve(problem: Any, settings: ControllerSettings, step: int,
           faults: list[list[dict[str, Any]]], warm: WarmStart | None) -> BatchSolution:
    """The batch's solution; swarm by swarm when the batched solve raises (``warm``: the
    previous step's warm start of the nearest-command correction)."""
    try:
        return solve_pinv_batch(problem, settings, warm)
    except STEP_ERRORS:
        pass
    B, n, m = problem.u.shape[0], problem.n, problem.m
    sol = BatchSolution(
        qdot=np.zeros((B, n, 3)), iterations=np.zeros(B, dtype=np.intp),
        converged=np.zeros(B, dtype=bool), task_residual=np.zeros(B),
        null_ratio=np.ones(B), promoted=np.zeros((B, n), dtype=bool),
        rank=np.zeros(B, dtype=np.intp), cholesky=np.zeros(B, dtype=bool),
        clipped=np.zeros(B, dtype=bool), finite=np.ones(B, dtype=bool),
        clip_correction=np.zeros(B),
        warm=WarmStart(np.zeros((B, m)), np.zeros(B, dtype=bool)))
    assert sol.warm is not None
    for b in range(B):  # only after a fault: isolates the failing swarm
        index = np.array([b])
        try:
            one = solve_pinv_batch(take(problem, index), settings,
                                   None if warm is None else warm.take(index))
        except STEP_ERRORS as exc:
            faults[b].append({"step": step, "time": problem.time,
                              "error": f"{type(exc).__name__}: {exc}"})
            continue
        for name in ("qdot", "iterations", "converged", "task_residual", "null_ratio",
                     "promoted", "rank", "cholesky", "clipped", "finite",
                     "clip_correction"):
            getattr(sol, name)[b] = getattr(one, name)[0]
        if one.warm is not None:
            sol.warm.lam[b], sol.warm.penalised[b] = one.warm.lam[0], one.warm.penalised[0]
    return sol


def _pinv_fields(sol: BatchSolution) -> dict[str, np.ndarray]:
    """The per-step diagnostics ``(B,)`` of a pinv batch step."""
    return {"iterations": sol.iterations, "converged": sol.converged,
            "task_residual": sol.task_residual, "null_ratio": sol.null_ratio,
            "promoted": sol.promoted.sum(axis=1), "rank": sol.rank, "clipped": sol.clipped,
            "clip_correction": (np.zeros(sol.clipped.shape) if sol.clip_correction is None
                                else sol.clip_correction)}


def _run_batch(scenarios: list[Scenario], settings: list[ControllerSettings], dt: float,
               duration: float, steps: int, backend: str, options: dict[str, Any]
               ) -> list[Result]:
    """``steps`` batched steps of command then plant (the ideal single integrator)."""
    builder = BatchBuilder(scenarios, settings, dt)
    B, n, m = builder.B, builder.n, builder.m
    shared = settings[0]
    qp = None
    if backend == Backend.QP:
        opts = split_options(backend, options, scenarios[0].controller)[1]
        assert isinstance(opts, QPOptions)
        qp = BatchQP(scenarios, settings, opts, builder, dt)
    t: np.ndarray = dt * np.arange(steps + 1)
    pos = np.empty((B, steps + 1, n, 3))
    vel = np.empty((B, steps, n, 3))
    plant_vel = np.empty((B, steps + 1, n, 3))
    cov = np.empty((B, steps + 1, m))
    des = np.empty((B, steps + 1, m))
    diag: dict[str, np.ndarray] = {k: np.zeros((B, steps), dtype=kind)
                                   for k, kind in DIAGNOSTIC_FIELDS.items()}
    diag["stage"][:] = Stage.PINV.code
    faults: list[list[dict[str, Any]]] = [[] for _ in range(B)]
    q = builder.initial.copy()
    plant_vel[:, 0] = 0.0  # the units start at rest: the rate limit ramps up
    des[:] = builder.desired[:, None, :]  # constant desired values (batch_key)
    reference = np.zeros((B, n, 3))
    warm: WarmStart | None = None  # the correction's warm start (as PinvBackend's)
    for s in range(steps):
        t0 = _clock()
        problem = builder.build(q, t[s], reference)
        t1 = _clock()
        if qp is not None:
            qdot, fields = qp.step(problem, plant_vel[:, s], reference, s, faults)
        else:
            sol = _solve(problem, shared, s, faults, warm)
            warm = sol.warm
            qdot, fields = sol.qdot, _pinv_fields(sol)
        qdot = builder.keep_in_area(q, qdot, reference)
        t2 = _clock()
        pos[:, s] = q
        vel[:, s] = qdot
        plant_vel[:, s + 1] = qdot  # the ideal plant flies the command
        cov[:, s] = problem.V
        for name, value in fields.items():
            diag[name][:, s] = value
        if problem.prioritised is not None:
            diag["prioritised"][:, s] = problem.prioritised.sum(axis=1)
        diag["build_time"][:, s] = (t1 - t0) / B
        diag["solve_time"][:, s] = (t2 - t1) / B
        if shared.rate_limited:
            reference = qdot
        q = q + dt * qdot
    pos[:, steps] = q
    cov[:, steps] = builder.coverage_of(q)
    vers = versions()
    out = []
    for b, sc in enumerate(scenarios):
        meta = {"scenario": sc.to_dict(), "backend": backend, "options": dict(options),
                "dt": dt, "duration": duration, "steps": steps, "complete": True,
                "versions": vers, "plant": "single_integrator", "batch": B}
        if faults[b]:
            meta["faults"] = faults[b]
        # swarm-major arrays: each result's arrays are contiguous views of the batch's
        # (no second copy of the trajectories)
        out.append(Result(t=t.copy(), positions=pos[b], velocities=vel[b],
                          coverage=cov[b], desired=des[b],
                          diagnostics={k: v[b] for k, v in diag.items()}, meta=meta,
                          plant_velocities=plant_vel[b]))
    return out


_clock = time.perf_counter

