"""The control step: its problem record, the builder, the secondary fields and the limits."""

from .builder import StepBuilder, build_step
from .context import StepContext
from .problem import StepProblem

__all__ = ["StepBuilder", "StepContext", "StepProblem", "build_step"]
