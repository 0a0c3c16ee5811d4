"""One control step as plain arrays: :class:`StepProblem`.

Formulation document: ``formulations/pinv.md`` (the task and the secondary vector);
the backends in :mod:`capswarm_qp.backends` solve a StepProblem, they never build one
(:mod:`capswarm_qp.step.builder` does).

    task = K (Vd - V) + dVd/dt                          [1/s]
    u    = K_N (v_r + v_c + v_o + v_LOS)                [m/s]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..geometry.distance import DistanceRows
from .velocity_sets import VelocitySets


@dataclass
class StepProblem:
    """Everything a backend needs for one step; plain arrays, no solver objects.

    A batch of B swarms of one shape is the same record with a leading axis of length B
    on every array (``J`` ``(B, m, 3n)``, ``u`` ``(B, n, 3)``, ...; ``time`` shared).

    Attributes:
        time: Time of the step [s].
        positions: ``(n, 3)`` [m].
        J: Coverage Jacobian, flat unit-major ``(m, 3n)``: column ``3*i + a`` is unit i,
            axis a [1/m]. Its m rows are the task rows: the objectives, or the asked
            (objective, modality) pairs (``Scenario.task_pairs``).
        V: Coverage ``(m,)``.
        desired: Vd(t) ``(m,)``.
        task: ``K (Vd - V) + dVd/dt`` ``(m,)`` [1/s].
        u: Secondary velocity ``K_N v`` ``(n, 3)`` [m/s].
        u_avoid: The collision-avoidance part of u (no line-of-sight term) ``(n, 3)`` [m/s].
        max_speed: Radius of each unit's speed ball ``(n,)`` [m/s] (the speed limit).
        clearance: Per unit, the smallest of: centre distance to another unit within the
            repulsion range, to an objective, and distance to an obstacle surface
            ``(n,)`` [m].
        f: Per-unit capability at each task row ``(m, n)``.
        in_shadow: ``(n, m_o, c)`` mask of units in each widened shadow of each objective.
        rows: Distance rows (qp backend with distance constraints), else None.
        rate: The rate balls ``(center (n, 3) [m/s], radius (n,) [m/s])``: each command
            within ``max_acceleration * dt`` of the previous one; None without rate limits.
        prioritised: ``(n,)`` mask of the units the sight priority weighed this step (u
            is then the nearest command in its metric); None: none.
    """

    time: float
    positions: NDArray[np.float64]
    J: NDArray[np.float64]
    V: NDArray[np.float64]
    desired: NDArray[np.float64]
    task: NDArray[np.float64]
    u: NDArray[np.float64]
    u_avoid: NDArray[np.float64]
    max_speed: NDArray[np.float64]
    clearance: NDArray[np.float64]
    f: NDArray[np.float64]
    in_shadow: NDArray[np.bool_] = field(repr=False)
    rows: DistanceRows | None = None
    rate: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    prioritised: NDArray[np.bool_] | None = None

    @property
    def sets(self) -> VelocitySets:
        """Each unit's velocity set: the speed ball, intersected with the rate ball."""
        if self.rate is None:
            return VelocitySets(self.max_speed)
        return VelocitySets(self.max_speed, self.rate[0], self.rate[1])

    @property
    def n(self) -> int:
        """Number of units."""
        return int(self.positions.shape[-2])

    @property
    def m(self) -> int:
        """Number of task rows (objectives, or asked (objective, modality) pairs)."""
        return int(self.V.shape[-1])
