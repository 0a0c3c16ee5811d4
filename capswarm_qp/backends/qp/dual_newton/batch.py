"""The semismooth dual Newton method for a batch of swarms (one set of kernels).

Formulation document: ``formulations/dual_newton.md`` (sections "The method" and "In a
batch"). :func:`~capswarm_qp.backends.qp.dual_newton.solve_dual_newton` is the batch of
one of :func:`solve_dual_newton_batch`.

Each swarm b of the batch solves its own strict or weighted step

    min |x - u|^2 + (weighted: (J x - task)^T R^-1 (J x - task) / 2 ...)
    s.t. J x = task (strict),  x_i in B_i (n R_i)

through its m-dimensional dual: x(lam) = Proj(u - J^T lam / 2), gradient
J x(lam) - task - R lam, generalised Hessian -(1/2) J D J^T - R (module
:mod:`.newton`). R is ``diag(reg)`` of the weighted formulation (``weight``,
``weighted_rows``) or, for the pinv law's nearest command (``metric_weight`` w), the
scale-free ``J J^T / (2 w)``: the penalty w dist(x, {J x = task})^2 on the affine set's
Euclidean distance, so that H = (1/2) J (D + I / w) J^T never turns singular.

The iteration is compiled (:mod:`capswarm_qp.backends.compiled`): one call runs every
swarm's Newton steps, projections and line searches, swarm after swarm, so a batch pays
the call once and a swarm that converges early costs nothing more. Every swarm gets
exactly the arithmetic it gets alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ....jit import arg
from ...balls import VelocitySets
from ...compiled import newton_steps

#: The line search ends where |phi'(s)| <= ``tolerance`` phi'(0) (a strong Wolfe
#: curvature condition without a sufficient-increase test: the dual never fell in
#: 11,383 searches, checked in review); the default, for the qp backend's solver [-].
SEARCH_TOLERANCE = 1e-3


@dataclass
class BatchDualNewton:
    """Answer of :func:`solve_dual_newton_batch`, per swarm.

    Attributes:
        x: Velocities ``(B, n, 3)`` [m/s] (inside every set by construction).
        lam: Final multipliers ``(B, m)``.
        iterations: Newton steps taken ``(B,)``.
        converged: |grad|_inf <= tol max(1, |task|_inf) ``(B,)``.
        infeasible: The test for an unattainable task fired (strict swarms, and rows
            beside ``weighted_rows``) ``(B,)``.
        residual: |J x - task| [1/s] ``(B,)``.
        evaluations: Primal points evaluated (one per line-search trial, the full step
            included, plus one for the start point; under a deadline too, where each
            one-step call resumes from the point the last one kept) ``(B,)``.
    """

    x: NDArray[np.float64]
    lam: NDArray[np.float64]
    iterations: NDArray[np.intp]
    converged: NDArray[np.bool_]
    infeasible: NDArray[np.bool_]
    residual: NDArray[np.float64]
    evaluations: NDArray[np.intp]


def solve_dual_newton_batch(
    J: NDArray[np.float64],
    task: NDArray[np.float64],
    u: NDArray[np.float64],
    sets: VelocitySets,
    lam0: NDArray[np.float64] | None = None,
    weight: float | None = None,
    tol: float = 1e-12,
    max_iter: int | NDArray[np.intp] = 60,
    ridge: float = 1e-12,
    weighted_rows: int | None = None,
    metric_weight: float | None = None,
    deadline: float | None = None,
    penalised: NDArray[np.bool_] | None = None,
    search_tolerance: float = SEARCH_TOLERANCE,
) -> BatchDualNewton:
    """Semismooth Newton on the dual of B strict or weighted steps at once.

    Args:
        J: Task Jacobians ``(B, m, 3n)``.
        task: Tasks ``(B, m)`` [1/s].
        u: Points to project ``(B, n, 3)`` [m/s].
        sets: The velocity sets with a leading batch axis (radius ``(B, n)``, center
            ``(B, n, 3)`` and rate ``(B, n)`` or None).
        lam0: Warm start of the multipliers ``(B, m)``, or None (zeros).
        weight: w of the weighted formulation (R = I / (2 w) on the first
            ``weighted_rows`` rows, default all); None for the strict dual.
        tol: Stop when |grad|_inf <= tol * max(1, |task|_inf), per swarm.
        max_iter: Newton step cap, for all swarms or per swarm ``(B,)``.
        ridge: Relative ridge added to J D J^T (times its trace / m) where units are not
            inside their sets.
        weighted_rows: See ``weight``.
        metric_weight: w of the scale-free penalty w dist(x, {J x = task})^2 (R = J J^T /
            (2 w)); excludes ``weight``.
        penalised: With ``metric_weight``: the swarms ``(B,)`` that get the penalty; the
            others solve the strict dual (R = 0) in the same iteration, each with its own
            arithmetic (None: all penalised).
        search_tolerance: The line search ends at |phi'(s)| <= this times phi'(0)
            (the kernel's line search, :mod:`capswarm_qp.backends.compiled`).
        deadline: ``time.perf_counter()`` value after which no swarm takes a further
            Newton step (their answers are then not converged).
    """
    B, m = J.shape[0], J.shape[1]
    u = np.asarray(u, dtype=float)
    u = u.reshape(B, -1, 3) if B else u.reshape(0, J.shape[2] // 3, 3)  # (-1: no n at B = 0)
    if weight is not None and metric_weight is not None:
        raise ValueError("weight and metric_weight exclude each other")
    reg: NDArray[np.float64] | None = None
    R: NDArray[np.float64] | None = None
    if weight is not None:
        reg = np.zeros(m)
        reg[: m if weighted_rows is None else weighted_rows] = 1.0 / (2.0 * weight)
    if penalised is not None and metric_weight is None:
        raise ValueError("penalised needs metric_weight")
    strict = np.full(B, weight is None and metric_weight is None)
    if metric_weight is not None:
        R = (J @ np.swapaxes(J, -1, -2)) / (2.0 * metric_weight)
        if penalised is not None:
            strict = ~np.asarray(penalised, dtype=bool)
            R = np.where(strict[:, None, None], 0.0, R)
    cap = (np.full(B, max_iter, dtype=np.int64) if isinstance(max_iter, int | np.integer)
           else arg(np.broadcast_to(np.asarray(max_iter), (B,)), np.int64))
    # the runaway test only where the dual can be unbounded: the strict dual, or hard
    # rows beside weighted ones (a penalised dual is strongly concave: its multipliers
    # may legitimately grow to w times the gap)
    watch = strict | (weighted_rows is not None)
    # (float: an int ridge or tolerance, e.g. ridge=0, would compile another variant)
    return _run(arg(J), arg(task), arg(u), sets, R, reg, lam0, tol, cap, watch, strict,
                float(ridge), float(search_tolerance), deadline)


def _check_shapes(J: NDArray[np.float64], task: NDArray[np.float64],
                  u: NDArray[np.float64], sets: VelocitySets) -> None:
    """The kernel indexes without bounds checks: an array shorter than the batch's shape
    (e.g. rate-limited sets without the leading batch axis) would be read past its end."""
    B, m, n = J.shape[0], J.shape[1], u.shape[1]
    c, s = sets.center, sets.rate
    if (J.shape == (B, m, 3 * n) and task.shape == (B, m)
            and (c is None or s is None or (c.shape == (B, n, 3) and s.shape == (B, n)))):
        return
    want = {"J": (J.shape, (B, m, 3 * n)), "task": (task.shape, (B, m))}
    if c is not None and s is not None:
        want["sets.center"] = (c.shape, (B, n, 3))
        want["sets.rate"] = (s.shape, (B, n))
    for key, (got, shape) in want.items():
        if got != shape:
            raise ValueError(f"{key}: shape {got}, expected {shape} (B, m, n = {B}, {m}, {n})")


def _run(J: NDArray[np.float64], task: NDArray[np.float64], u: NDArray[np.float64],
         sets: VelocitySets, R: NDArray[np.float64] | None, reg: NDArray[np.float64] | None,
         lam0: NDArray[np.float64] | None, tol: float, cap: NDArray[np.int64],
         watch: NDArray[np.bool_], strict: NDArray[np.bool_], ridge: float,
         tolerance: float, deadline: float | None) -> BatchDualNewton:
    """The compiled iteration (:func:`capswarm_qp.backends.compiled.newton_steps`): all
    steps in one call, or, with a ``deadline``, one Newton step of every swarm per call
    until it passes."""
    B, m, n = J.shape[0], J.shape[1], u.shape[1]
    _check_shapes(J, task, u, sets)
    lam = (np.zeros((B, m)) if lam0 is None or lam0.shape != (B, m)
           else np.array(lam0, dtype=float, order="C"))  # (a copy: never written back)
    rate_limited = sets.rate_limited
    center = arg(sets.center) if sets.center is not None and rate_limited else np.zeros((1, n, 3))
    rate = arg(sets.rate) if sets.rate is not None and rate_limited else np.zeros((1, n))
    radius = arg(sets.radius if sets.radius.shape == (B, n)
                  else np.broadcast_to(sets.radius, (B, n)))
    Rc = np.zeros((1, m, m)) if R is None else arg(R)
    regc = np.zeros(m) if reg is None else reg
    x, g = np.zeros((B, n, 3)), np.zeros((B, m))
    it = np.zeros(B, dtype=np.int64)
    evaluations = np.zeros(B, dtype=np.int64)
    done = np.zeros(B, dtype=bool)
    infeasible = np.zeros(B, dtype=bool)
    scale, converged, residual = np.empty(B), np.zeros(B, dtype=bool), np.empty(B)
    horizon = int(cap.max(initial=0)) if watch.any() else 0
    hist_l, hist_g = np.zeros((B, horizon)), np.zeros((B, horizon))
    keep = deadline is not None
    size = B if keep else 1
    held = np.zeros(size, dtype=bool)
    kk_h, case_h = np.zeros((size, n)), np.zeros((size, n), dtype=np.int8)
    a_h, b_h = np.zeros((size, n, 3)), np.zeros((size, n, 3))
    while True:
        # (a last call of no step writes the answers of the swarms the deadline stopped)
        steps = (1 << 30 if deadline is None
                 else 0 if time.perf_counter() > deadline else 1)
        newton_steps(J, task, u, radius, center, rate, rate_limited, Rc, R is not None, regc,
                     lam, x, g, it, done, infeasible, evaluations, hist_l, hist_g, scale,
                     cap, watch, strict, ridge, tolerance, steps,
                     keep, held, kk_h, a_h, b_h, case_h, float(tol), converged,
                     residual, steps != 1)
        if steps != 1 or done.all():
            break
    return BatchDualNewton(x=x, lam=lam, iterations=it.astype(np.intp),
                           converged=converged, infeasible=infeasible, residual=residual,
                           evaluations=evaluations.astype(np.intp))
