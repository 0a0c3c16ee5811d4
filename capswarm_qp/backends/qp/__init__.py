"""The qp backend: sparse programs, one builder per formulation, solver adapters behind a
registry, residual checks, and the backend that chains them (``formulations/qp.md``)."""

from .backend import QPBackend
from .solvers import SOLVERS, SolverAdapter, available_solvers

__all__ = ["SOLVERS", "QPBackend", "SolverAdapter", "available_solvers"]
