"""Exact speed-ball projection by semismooth Newton on the m-dimensional dual."""

from .newton import DualNewtonResult, solve_dual_newton
from .rows import RowsResult, solve_dual_newton_rows

__all__ = ["DualNewtonResult", "RowsResult", "solve_dual_newton", "solve_dual_newton_rows"]
