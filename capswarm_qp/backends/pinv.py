"""The paper's law: pseudoinverse + null-space projection (eq. 9) with the iterative
null-space speed correction (Section III.B.3) and avoidance promotion (Section III.B.1).

Formulation document: ``formulations/pinv.md``.

    qdot^d = J^+ task + N u,          N v = v - J^+ (J v)            (eq. 9)
    repeat: qdot^d += N (clip(qdot^d) - qdot^d)  until every unit is within its limit
    finally: radial clip of every unit to its own limit

The correction loop is an alternating projection between the affine set
{J qdot = J qdot^d} and the product of the speed balls (ERRATA item 4: the printed
``(I - J*J)`` is the projector ``I - J^+ J``). Nothing 3n x 3n is formed. With rate
limits the balls become their intersections with the rate balls (the same loop, the
closed-form projection of :mod:`capswarm_qp.backends.balls`;
``formulations/smooth_commands.md``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..enums import Status
from ..settings import ControllerSettings
from ..step.problem import StepProblem
from .balls import VelocitySets, project
from .row_space import RowSpace
from .solution import StepSolution

#: With rate limits, the correction stops when an iteration changes it by less than this
#: fraction of itself: the alternating projection has (nearly) reached its fixed point,
#: the task cannot be met inside the sets, and the final projection makes the command
#: feasible anyway.
STAGNATION = 1e-6


def clip_speeds(
    qdot: NDArray[np.float64], vmax: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Radially clip each unit's velocity ``(n, 3)`` to its limit ``(n,)`` [m/s].

    Returns the clipped velocities and the mask of units that were over their limit.
    """
    speed = np.sqrt(np.einsum("na,na->n", qdot, qdot))
    return qdot * (vmax / np.maximum(speed, vmax))[:, None], speed > vmax


def promoted_units(
    problem: StepProblem, row_space: RowSpace, settings: ControllerSettings
) -> NDArray[np.intp]:
    """Units whose avoidance must become primary this step.

    A unit is promoted when its clearance is below ``promote_distance`` and the null-space
    projection of its own avoidance vector (zero for every other unit) keeps less than
    ``promote_ratio`` of its norm: ||N e_i||^2 = |a_i|^2 - w_i^T (J J^T)^+ w_i with
    w_i = J_i a_i, computed for all candidates at once.
    """
    a = problem.u_avoid
    norm2 = np.einsum("na,na->n", a, a)
    cand = np.flatnonzero((problem.clearance < settings.promote_distance) & (norm2 > 0.0))
    if cand.size == 0:
        return cand
    n = problem.n
    Jc = problem.J.reshape(problem.m, n, 3)[:, cand, :]
    W = np.einsum("mca,ca->mc", Jc, a[cand])  # (m, candidates)
    kept = norm2[cand] - np.einsum("mc,mc->c", W, row_space.solve(W))
    ratio = np.sqrt(np.clip(kept, 0.0, None) / norm2[cand])
    return cand[ratio < settings.promote_ratio]


def _outside(q3: NDArray[np.float64], sets: VelocitySets, tolerance: float
             ) -> NDArray[np.bool_]:
    """Units beyond their speed or rate ball by more than ``tolerance`` (relative)."""
    over = np.sqrt(np.einsum("na,na->n", q3, q3)) > sets.radius * (1.0 + tolerance)
    if sets.center is not None and sets.rate is not None:
        w = q3 - sets.center
        over |= np.sqrt(np.einsum("na,na->n", w, w)) > sets.rate * (1.0 + tolerance)
    return over


def clip_sets(q3: NDArray[np.float64], sets: VelocitySets
               ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The projection onto the sets (the radial clip without rate limits) and the units
    it moved."""
    if not sets.rate_limited:
        return clip_speeds(q3, sets.radius)
    x = project(q3, sets).x
    return x, np.any(x != q3, axis=1)


def solve_pinv(problem: StepProblem, settings: ControllerSettings) -> StepSolution:
    """Solve one step with the paper's law (eq. 9 + speed correction).

    Args:
        problem: The step data (see :func:`capswarm_qp.step.build_step`).
        settings: Gains and options (promotion, iteration cap, tolerances).

    Returns:
        A :class:`StepSolution` whose every unit is within its own speed limit.
    """
    n, m = problem.n, problem.m
    J, task = problem.J, problem.task
    vmax = problem.max_speed
    sets = problem.sets
    u = problem.u.reshape(-1).copy()
    row_space = RowSpace(J, settings.rcond)

    unorm = float(np.linalg.norm(u))
    null_ratio = float(np.linalg.norm(row_space.project(u)) / unorm) if unorm > 0 else 1.0

    promoted = np.zeros(0, dtype=np.intp)
    J_eff, task_eff, row_space_eff = J, task, row_space
    if settings.promote and m:
        promoted = promoted_units(problem, row_space, settings)
        if promoted.size:
            # Task-priority swap: the promoted units follow their avoidance vector (within
            # their limits); the coverage task is met by the others, in the null space of
            # the promoted units' motion.
            x_p, _ = clip_sets(problem.u_avoid[promoted], VelocitySets(
                vmax[promoted], None if sets.center is None else sets.center[promoted],
                None if sets.rate is None else sets.rate[promoted]))
            J3 = J.reshape(m, n, 3).copy()
            task_eff = task - np.einsum("mpa,pa->m", J3[:, promoted, :], x_p)
            J3[:, promoted, :] = 0.0
            J_eff = J3.reshape(m, 3 * n)
            row_space_eff = RowSpace(J_eff, settings.rcond)
            u3 = u.reshape(n, 3)
            u3[promoted] = x_p

    qdot = row_space_eff.pinv(task_eff) + row_space_eff.project(u) if m else u
    q3 = qdot.reshape(n, 3)

    limit = vmax * (1.0 + settings.speed_tolerance)
    iterations = 0
    converged = False
    previous: NDArray[np.float64] | None = None
    while True:
        if sets.rate_limited:
            if not _outside(q3, sets, settings.speed_tolerance).any():
                converged = True
                break
            if iterations >= settings.max_iterations:
                break
            correction = project(q3, sets).x - q3
            # the alternating projection has reached its fixed point: the task cannot be
            # met inside the sets (e.g. the ramp-up from rest); more iterations change
            # nothing (within STAGNATION of the correction)
            if previous is not None and float(np.abs(correction - previous).max()) <= (
                    STAGNATION * max(float(np.abs(correction).max()), 1e-300)):
                break
            previous = correction
        else:
            speed = np.sqrt(np.einsum("na,na->n", q3, q3))
            if not (speed > limit).any():
                converged = True
                break
            if iterations >= settings.max_iterations:
                break
            # v_corr = clip(qdot) - qdot, unit by unit; then qdot += N v_corr
            correction = q3 * (vmax / np.maximum(speed, vmax) - 1.0)[:, None]
        qdot = qdot + row_space_eff.project(correction.reshape(-1))
        q3 = qdot.reshape(n, 3)
        iterations += 1

    q3, over = clip_sets(q3, sets)
    residual = float(np.linalg.norm(J @ q3.reshape(-1) - task)) if m else 0.0
    status = Status.OK
    if not np.all(np.isfinite(q3)):
        # Never command a non-finite velocity: hold position and report it.
        q3 = np.zeros_like(q3)
        converged, status = False, Status.NONFINITE
    return StepSolution(
        qdot=q3, iterations=iterations, converged=converged, task_residual=residual,
        null_ratio=null_ratio, promoted=promoted, rank=row_space.rank, inverse=row_space.method,
        clipped=bool(over.any()), status=status,
    )


class PinvBackend:
    """The paper's law as a backend (no options beyond the controller settings)."""

    def __init__(self, n: int, settings: ControllerSettings, options: object = None) -> None:
        self.n = n
        self.settings = settings

    def solve(self, problem: StepProblem) -> StepSolution:
        return solve_pinv(problem, self.settings)
