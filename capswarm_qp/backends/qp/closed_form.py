"""Closed forms of the formulations and when one is the answer of the step.

Formulation document: ``formulations/qp.md`` (section "Closed-form shortcut"). Each
formulation computes its own unconstrained optimum (``formulations/*.py``); when it meets
every constraint (speed balls, distance rows) and meets the task as the formulation asks,
it is the provable optimum of the constrained program and no solver runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ...geometry.distance import DistanceRows
from ..balls import VelocitySets


@dataclass
class ClosedForm:
    """The unconstrained optimum of a formulation.

    Attributes:
        qdot: ``(n, 3)`` [m/s].
        exact_task: Whether the optimum is exact for the formulation (strict: J has full
            row rank, so J qdot = task).
        note: Why the closed form cannot be used (empty when it can).
    """

    qdot: NDArray[np.float64]
    exact_task: bool
    note: str = ""


def meets_constraints(qdot: NDArray[np.float64], sets: VelocitySets,
                      rows: DistanceRows) -> bool:
    """Whether ``qdot`` ``(n, 3)`` is finite, inside every velocity set (speed balls,
    rate balls) and meets every distance row (to a relative 1e-12)."""
    if not np.isfinite(qdot).all():
        return False
    if not (np.sqrt(np.einsum("na,na->n", qdot, qdot)) <= sets.radius).all():
        return False
    if sets.center is not None and sets.rate is not None:
        w = qdot - sets.center
        if not (np.sqrt(np.einsum("na,na->n", w, w)) <= sets.rate).all():
            return False
    return rows.count == 0 or bool(
        np.all(rows.values(qdot) >= rows.bound - 1e-12 * (1 + np.abs(rows.bound))))
