"""The answer of a backend for one step: :class:`StepSolution` and its diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..enums import Stage, Status

#: Per-step diagnostics recorded by :func:`capswarm_qp.simulate` (name -> dtype).
DIAGNOSTIC_FIELDS: dict[str, type] = {
    "iterations": np.int32,
    "converged": np.bool_,
    "task_residual": np.float64,
    "null_ratio": np.float64,
    "promoted": np.int32,
    "prioritised": np.int32,
    "rank": np.int32,
    "clipped": np.bool_,
    "clip_correction": np.float64,
    "build_time": np.float64,
    "solve_time": np.float64,
    "stage": np.int8,
    "rows": np.int32,
    "relaxed": np.int32,
    "max_relaxation": np.float64,
    "fallbacks": np.int8,
}


@dataclass
class StepSolution:
    """Commanded velocities and what it took to get them.

    Attributes:
        qdot: Commanded velocities ``(n, 3)`` [m/s], within every unit's speed limit.
        iterations: Speed-correction iterations used.
        converged: Whether the speed correction reached every limit before its cap.
        task_residual: ``||J qdot - task||`` [1/s].
        null_ratio: ``||N u|| / ||u||`` of the secondary vector (1 when u = 0).
        promoted: Indices of units whose avoidance was promoted to the primary task.
        prioritised: Units that the sight priority weighed (blind to what they serve;
            ``formulations/secondary_fields.md``, "Sight priority"), set by the
            controller from the step problem.
        rank: Numerical rank of J used by the pseudoinverse.
        inverse: ``"cholesky"`` or ``"truncated"``.
        clipped: Whether the final radial clip changed any unit's velocity.
        clip_correction: The largest distance of a unit's command, as the law or the
            solver gave it, from its projection onto the velocity sets [m/s] (the change
            the final clip makes, or would make where the nearest command is sent as it
            is): 0 or a tolerance-level excess when the law met every limit itself (a
            non-finite command is reported by ``status``, not here).
        build_time / solve_time: Wall time of building and solving the step [s].
        status: :class:`~capswarm_qp.enums.Status`: ``ok``, or what went wrong and how
            it was handled (``nonfinite``: the law produced a non-finite command,
            replaced by zero velocity).
        stage: Which path produced qdot (:class:`~capswarm_qp.enums.Stage`; recorded as
            its integer code).
        solver: The solver that produced qdot (qp backend).
        rows: Number of distance rows (qp backend).
        relaxed: Rows relaxed by their slack; max_relaxation: the largest slack [m/s].
        fallbacks: Solvers that failed before the one used (pinv fallback included).
        events: Human-readable notes of failures and fallbacks in this step.
    """

    qdot: NDArray[np.float64]
    iterations: int = 0
    converged: bool = True
    task_residual: float = 0.0
    null_ratio: float = 1.0
    promoted: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    prioritised: int = 0
    rank: int = 0
    inverse: str = "cholesky"
    clipped: bool = False
    clip_correction: float = 0.0
    build_time: float = 0.0
    solve_time: float = 0.0
    status: Status = Status.OK
    stage: Stage = Stage.PINV
    solver: str = ""
    rows: int = 0
    relaxed: int = 0
    max_relaxation: float = 0.0
    fallbacks: int = 0
    events: list[str] = field(default_factory=list)

    def record(self) -> dict[str, float | int | bool]:
        """The scalar diagnostics, keyed as :data:`DIAGNOSTIC_FIELDS`."""
        return {
            "iterations": self.iterations, "converged": self.converged,
            "task_residual": self.task_residual, "null_ratio": self.null_ratio,
            "promoted": int(self.promoted.size), "prioritised": self.prioritised,
            "rank": self.rank, "clipped": self.clipped,
            "clip_correction": self.clip_correction,
            "build_time": self.build_time, "solve_time": self.solve_time,
            "stage": Stage(self.stage).code, "rows": self.rows, "relaxed": self.relaxed,
            "max_relaxation": self.max_relaxation, "fallbacks": self.fallbacks,
        }
