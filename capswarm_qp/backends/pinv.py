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

The smooth law's correction (``speed_correction = "nearest"``) replaces the loop by the
point that the loop only approaches, slowly: the command within the sets nearest eq. 9's
that keeps the task (or, where none does, the one nearest the task's affine set), by the
dual Newton method (:mod:`capswarm_qp.backends.nearest`; ``formulations/pinv.md``
section "The nearest command").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..enums import Status
from ..settings import ControllerSettings
from ..step.problem import StepProblem
from .balls import VelocitySets, flat_sets, outside, project, subsets
from .nearest import WarmStart, nearest_correction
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
    """Radially clip each unit's velocity ``(..., n, 3)`` to its limit ``(..., n)`` [m/s].

    Returns the clipped velocities and the mask of units that were over their limit.
    """
    speed = np.sqrt(np.einsum("...na,...na->...n", qdot, qdot))
    return qdot * (vmax / np.maximum(speed, vmax))[..., None], speed > vmax


def promoted_units(
    problem: StepProblem, row_space: RowSpace, settings: ControllerSettings
) -> NDArray[np.intp]:
    """Indices of the units of one swarm whose avoidance must become primary this step
    (:func:`promoted_mask` of the batch of one)."""
    return np.flatnonzero(promoted_mask(_batch_of_one(problem), row_space.stacked(),
                                        settings)[0])


def promoted_mask(
    problem: StepProblem, row_space: RowSpace, settings: ControllerSettings
) -> NDArray[np.bool_]:
    """Units whose avoidance must become primary this step, as a mask ``(B, n)`` of a
    batch (``problem`` and ``row_space`` with a leading axis).

    A unit is promoted when its clearance is below ``promote_distance`` and the null-space
    projection of its own avoidance vector (zero for every other unit) keeps less than
    ``promote_ratio`` of its norm: ||N e_i||^2 = |a_i|^2 - w_i^T (J J^T)^+ w_i with
    w_i = J_i a_i, computed for all candidates at once.
    """
    a = problem.u_avoid
    B, n, m = a.shape[0], problem.n, problem.m
    norm2 = np.einsum("bna,bna->bn", a, a)
    cand = (problem.clearance < settings.promote_distance) & (norm2 > 0.0)
    out = np.zeros((B, n), dtype=bool)
    swarms = np.flatnonzero(cand.any(axis=1))
    if swarms.size == 0:
        return out
    J4 = problem.J[swarms].reshape(swarms.size, m, n, 3)
    W = np.einsum("smna,sna->smn", J4, a[swarms])  # (swarms, m, units)
    kept = norm2[swarms] - np.einsum("smn,smn->sn", W, row_space.solve(W, swarms))
    c = cand[swarms]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.sqrt(np.clip(kept, 0.0, None) / np.where(c, norm2[swarms], 1.0))
    out[swarms] = c & (ratio < settings.promote_ratio)
    return out


def clip_sets(q3: NDArray[np.float64], sets: VelocitySets
               ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The projection onto the sets (the radial clip without rate limits) and the units
    it moved; ``q3`` ``(..., n, 3)`` with sets of the same leading shape."""
    if not sets.rate_limited:
        return clip_speeds(q3, sets.radius)
    assert sets.center is not None and sets.rate is not None
    flat = VelocitySets(sets.radius.reshape(-1), sets.center.reshape(-1, 3),
                        sets.rate.reshape(-1))
    x = project(q3.reshape(-1, 3), flat).x.reshape(q3.shape)
    return x, np.any(x != q3, axis=-1)


def _correct(qdot: NDArray[np.float64], sets: VelocitySets, row_space: RowSpace,
             settings: ControllerSettings, n: int
             ) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """The iterative speed correction of every swarm of a batch, in place on ``qdot``
    ``(B, 3n)``: iterations and convergence per swarm. A swarm that has converged,
    stagnated or reached the cap leaves the working set (the others go on without it,
    on compact copies of their data); while every swarm goes on, nothing is copied."""
    B = qdot.shape[0]
    iterations = np.zeros(B, dtype=np.intp)
    converged = np.zeros(B, dtype=bool)
    rate_limited = sets.rate_limited
    tolerance, cap = settings.speed_tolerance, settings.max_iterations
    ids = np.arange(B)  # the working set
    work, rs, sub, flat = qdot, row_space, sets, flat_sets(sets)  # work is qdot while full
    previous: NDArray[np.float64] | None = None  # the last correction of each swarm
    count = 0  # iterations of every swarm of the working set
    while True:
        q3 = work.reshape(-1, n, 3)
        if rate_limited:
            go = outside(q3, sub, tolerance).any(axis=1)
        else:
            speed = np.sqrt(np.einsum("bna,bna->bn", q3, q3))
            go = (speed > sub.radius * (1.0 + tolerance)).any(axis=1)
        converged[ids[~go]] = True
        if count >= cap or not go.any():
            break
        if rate_limited:
            correction = project(q3.reshape(-1, 3), flat).x.reshape(q3.shape) - q3
            # the alternating projection has reached its fixed point: the task cannot be
            # met inside the sets (e.g. the ramp-up from rest); more iterations change
            # nothing (within STAGNATION of the correction)
            if previous is not None:
                change = np.abs(correction - previous).max(axis=(1, 2))
                size = np.maximum(np.abs(correction).max(axis=(1, 2)), 1e-300)
                go &= change > STAGNATION * size
                if not go.any():
                    break
        else:
            # v_corr = clip(qdot) - qdot, unit by unit; then qdot += N v_corr
            correction = q3 * (sub.radius / np.maximum(speed, sub.radius) - 1.0)[..., None]
        if not go.all():  # some swarms are done: the others go on alone
            keep = np.flatnonzero(go)
            iterations[ids[~go]] = count
            if work is not qdot:
                qdot[ids] = work
            ids, work, correction = ids[keep], work[keep], correction[keep]
            rs, sub = rs.take(keep), subsets(sub, keep)
            flat = flat_sets(sub)
        previous = correction
        work += rs.project(correction.reshape(-1, 3 * n))
        count += 1
    iterations[ids] = count
    if work is not qdot:
        qdot[ids] = work
    return iterations, converged


@dataclass
class BatchSolution:
    """The law's answer for a batch of B swarms (one :class:`StepSolution` each, as
    arrays): ``qdot`` ``(B, n, 3)``, ``promoted`` ``(B, n)`` mask, the rest ``(B,)``;
    ``warm``: the nearest-command correction's warm start for the next step."""

    qdot: NDArray[np.float64]
    iterations: NDArray[np.intp]
    converged: NDArray[np.bool_]
    task_residual: NDArray[np.float64]
    null_ratio: NDArray[np.float64]
    promoted: NDArray[np.bool_]
    rank: NDArray[np.intp]
    cholesky: NDArray[np.bool_]
    clipped: NDArray[np.bool_]
    finite: NDArray[np.bool_]
    warm: WarmStart | None = None
    #: the final clip's largest change to a unit's command ``(B,)`` [m/s]
    clip_correction: NDArray[np.float64] | None = None

    def solution(self, b: int) -> StepSolution:
        """Swarm ``b``'s :class:`StepSolution`."""
        return StepSolution(
            qdot=self.qdot[b], iterations=int(self.iterations[b]),
            converged=bool(self.converged[b]), task_residual=float(self.task_residual[b]),
            null_ratio=float(self.null_ratio[b]), promoted=np.flatnonzero(self.promoted[b]),
            rank=int(self.rank[b]), inverse="cholesky" if self.cholesky[b] else "truncated",
            clipped=bool(self.clipped[b]),
            clip_correction=(0.0 if self.clip_correction is None
                             else float(self.clip_correction[b])),
            status=Status.OK if self.finite[b] else Status.NONFINITE)


def solve_pinv(problem: StepProblem, settings: ControllerSettings) -> StepSolution:
    """Solve one step with the paper's law (eq. 9 + speed correction): the batch of one
    of :func:`solve_pinv_batch`.

    Args:
        problem: The step data (see :func:`capswarm_qp.step.build_step`).
        settings: Gains and options (promotion, iteration cap, tolerances).

    Returns:
        A :class:`StepSolution` whose every unit is within its own speed limit.
    """
    return solve_pinv_batch(_batch_of_one(problem), settings).solution(0)


def _batch_of_one(problem: StepProblem) -> StepProblem:
    """One swarm's step problem with a leading batch axis of one (views)."""
    rate = None if problem.rate is None else (problem.rate[0][None], problem.rate[1][None])
    return StepProblem(problem.time, problem.positions[None], problem.J[None],
                       problem.V[None], problem.desired[None], problem.task[None],
                       problem.u[None], problem.u_avoid[None], problem.max_speed[None],
                       problem.clearance[None], problem.f, problem.in_shadow, rate=rate)


def solve_pinv_batch(problem: StepProblem, settings: ControllerSettings,
                     warm: WarmStart | None = None) -> BatchSolution:
    """The law for a batch: ``problem`` with a leading axis of B swarms sharing the
    solver settings. Each swarm iterates its speed correction until it converges (or
    stagnates, or reaches the cap); the finished ones are left out of later iterations,
    so that every swarm gets exactly what it gets alone. ``warm``: the previous step's
    :attr:`BatchSolution.warm` (the nearest-command correction's warm start), or None."""
    n, m = problem.n, problem.m
    J, task = problem.J, problem.task
    B = J.shape[0]
    sets = problem.sets
    u = problem.u.reshape(B, 3 * n).copy()
    row_space = RowSpace(J, settings.rcond)

    unorm = np.sqrt(np.einsum("bk,bk->b", u, u))
    Nu = row_space.project(u)
    with np.errstate(divide="ignore", invalid="ignore"):
        null_ratio = np.where(unorm > 0, np.sqrt(np.einsum("bk,bk->b", Nu, Nu)) / unorm, 1.0)

    promoted = np.zeros((B, n), dtype=bool)
    task_eff, row_space_eff = task, row_space
    if settings.promote and m:
        promoted = promoted_mask(problem, row_space, settings)
        swarms = np.flatnonzero(promoted.any(axis=1))
        if swarms.size:
            # Task-priority swap: the promoted units follow their avoidance vector (within
            # their limits); the coverage task is met by the others, in the null space of
            # the promoted units' motion.
            mask = promoted[swarms][..., None]
            x_p, _ = clip_sets(problem.u_avoid[swarms], subsets(sets, swarms))
            x_p = np.where(mask, x_p, 0.0)
            J3 = J[swarms].reshape(swarms.size, m, n, 3)
            task_eff = task.copy()
            task_eff[swarms] = task[swarms] - np.einsum("smna,sna->sm", J3, x_p)
            J_eff = np.where(mask[:, None], 0.0, J3).reshape(swarms.size, m, 3 * n)
            row_space_eff = row_space.replaced(swarms, RowSpace(J_eff, settings.rcond))
            u3 = u.reshape(B, n, 3)
            u3[swarms] = np.where(mask, x_p, u3[swarms])

    qdot = row_space_eff.pinv(task_eff) + row_space_eff.project(u) if m else u
    solved = np.zeros(B, dtype=bool)  # commands that are projections onto the sets
    nxt: WarmStart | None = None
    if settings.correction == "nearest" and m:
        iterations, converged, solved, nxt = nearest_correction(qdot, sets, row_space_eff, settings,
                                                      n, warm)
    else:
        iterations, converged = _correct(qdot, sets, row_space_eff, settings, n)

    q3, over = clip_sets(qdot.reshape(B, n, 3), sets)
    # how far the law's own command lies from its projection onto the sets, per unit
    # (a non-finite unit counts 0 here: the status reports it), also where the nearest
    # command is sent as it is
    with np.errstate(invalid="ignore"):
        moved = q3 - qdot.reshape(B, n, 3)
        gone = np.sqrt(np.einsum("bna,bna->bn", moved, moved))
    clip_correction = np.where(np.isfinite(gone), gone, 0.0).max(axis=1, initial=0.0)
    if solved.any():
        # the nearest command lies in its sets by construction (the closed-form
        # projection): projecting it again would only move it by round-off
        q3 = np.where(solved[:, None, None], qdot.reshape(B, n, 3), q3)
        over &= ~solved[:, None]
    if m:
        r = (J @ q3.reshape(B, 3 * n, 1))[..., 0] - task
        residual = np.sqrt(np.einsum("bm,bm->b", r, r))
    else:
        residual = np.zeros(B)
    finite: NDArray[np.bool_] = np.asarray(np.isfinite(q3).all(axis=(1, 2)))
    if not finite.all():
        # Never command a non-finite velocity: hold position and report it.
        q3 = np.where(finite[:, None, None], q3, 0.0)
        converged &= finite
    return BatchSolution(qdot=q3, iterations=iterations, converged=converged,
                         warm=nxt,
                         task_residual=residual, null_ratio=null_ratio, promoted=promoted,
                         rank=np.asarray(row_space.ranks), cholesky=row_space.cholesky,
                         clipped=np.asarray(over.any(axis=1)), finite=finite,
                         clip_correction=clip_correction)


class PinvBackend:
    """The paper's law as a backend (no options beyond the controller settings)."""

    def __init__(self, n: int, settings: ControllerSettings, options: object = None) -> None:
        self.n = n
        self.settings = settings
        self._warm: WarmStart | None = None

    def reset(self) -> None:
        """Forget the warm start of the nearest-command correction."""
        self._warm = None

    def solve(self, problem: StepProblem) -> StepSolution:
        """One step; the nearest-command correction starts from the previous step's
        :class:`WarmStart` (the same as :func:`~capswarm_qp.simulate_batch`'s)."""
        sol = solve_pinv_batch(_batch_of_one(problem), self.settings, self._warm)
        self._warm = sol.warm
        return sol.solution(0)
