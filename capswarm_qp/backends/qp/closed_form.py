"""The closed form of each formulation without constraints, and when it is the answer.

Formulation document: ``formulations/qp.md`` (section "Closed-form shortcut").

    strict:    x* = J^+ task + N u                                   (eq. 9)
    weighted:  x* = (I + w J^T J)^-1 (u + w J^T task) = u + J^T (I/w + J J^T)^-1 (task - J u)

When x* meets every constraint (speed balls, distance rows) and the task is exactly
representable (full row rank for strict), it is the provable optimum of the constrained
program and no solver runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ...enums import Formulation
from ...geometry.distance import DistanceRows
from ...step.problem import StepProblem
from ..row_space import RowSpace


@dataclass
class ClosedForm:
    """The unconstrained optimum of a formulation.

    Attributes:
        qdot: ``(n, 3)`` [m/s].
        exact_task: Whether J qdot = task is met exactly (strict: full row rank).
        note: Why the closed form cannot be used (empty when it can).
    """

    qdot: NDArray[np.float64]
    exact_task: bool
    note: str = ""


def closed_form(problem: StepProblem, row_space: RowSpace, formulation: Formulation,
                weight: float) -> ClosedForm:
    """The closed form of ``formulation`` for ``problem``."""
    n, m = problem.n, problem.m
    u = problem.u.reshape(-1)
    if formulation == Formulation.STRICT:
        cf = row_space.pinv(problem.task) + row_space.project(u) if m else u.copy()
        return ClosedForm(cf.reshape(n, 3), row_space.rank == m)
    J = problem.J
    K = J @ J.T + np.eye(m) / weight
    try:
        cf = u + J.T @ np.linalg.solve(K, problem.task - J @ u)
    except np.linalg.LinAlgError:  # I/w below the rounding of a singular J J^T
        return ClosedForm(u.reshape(n, 3).copy(), False,
                          "weighted closed form singular: shortcut skipped")
    return ClosedForm(cf.reshape(n, 3), True)


def meets_constraints(qdot: NDArray[np.float64], max_speed: NDArray[np.float64],
                      rows: DistanceRows) -> bool:
    """Whether ``qdot`` ``(n, 3)`` is finite, inside every speed ball and meets every
    distance row (to a relative 1e-12)."""
    if not np.all(np.isfinite(qdot)):
        return False
    if not np.all(np.linalg.norm(qdot, axis=1) <= max_speed):
        return False
    return rows.count == 0 or bool(
        np.all(rows.values(qdot) >= rows.bound - 1e-12 * (1 + np.abs(rows.bound))))
