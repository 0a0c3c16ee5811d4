"""Backends solve a :class:`~capswarm_qp.step.StepProblem`; they never build one."""

from .base import BACKENDS, BackendType, StepBackend
from .solution import DIAGNOSTIC_FIELDS, StepSolution

__all__ = ["BACKENDS", "DIAGNOSTIC_FIELDS", "BackendType", "StepBackend", "StepSolution"]
