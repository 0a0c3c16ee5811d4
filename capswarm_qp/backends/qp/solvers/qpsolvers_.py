"""Any QP solver known to qpsolvers, with the inscribed speed polytopes.

One adapter class per qpsolvers solver name is made by :func:`qpsolvers_adapter` and
registered as ``qpsolvers:NAME`` (``solvers/__init__.py``).
"""

from __future__ import annotations

import importlib.util
import warnings
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ....errors import SolveFailure
from ....settings import QPOptions
from ..program import CscCache, Program, stack_blocks
from ..residuals import QPSolution
from ..speed_sets import polyhedral_directions
from .base import SolverAdapter, check_interrupt
from .polytope import polytope_block

#: Settings passed to each solver for a tolerance ``tol``.
_SETTINGS = {
    "osqp": lambda tol: {"eps_abs": tol, "eps_rel": tol, "polishing": True,
                         "max_iter": 200000, "verbose": False},
    "proxqp": lambda tol: {"eps_abs": tol, "eps_rel": 0.0, "verbose": False},
    "piqp": lambda tol: {"eps_abs": tol, "eps_rel": tol, "verbose": False},
    "highs": lambda tol: {"dual_feasibility_tolerance": 1e-9,
                          "primal_feasibility_tolerance": 1e-9, "output_flag": False,
                          "log_to_console": False},
    "clarabel": lambda tol: {"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol},
    "scs": lambda tol: {"eps_abs": tol, "eps_rel": tol, "max_iters": 100000},
}
#: Solvers that take only dense matrices.
DENSE_ONLY = frozenset({"daqp", "quadprog"})
#: Solvers that use ``initvals``.
WARM_STARTED = frozenset({"osqp", "proxqp", "scs"})
#: Solvers whose tolerances cannot be set through qpsolvers here.
FIXED_TOLERANCE = frozenset({"daqp", "quadprog", "highs"})


class QpsolversAdapter(SolverAdapter):
    """A QP-only solver through ``qpsolvers.solve_problem``."""

    module: ClassVar[str] = "qpsolvers"
    exact_cones: ClassVar[bool] = False
    #: The qpsolvers solver name.
    sub: ClassVar[str] = ""

    def __init__(self, opts: QPOptions, n: int) -> None:
        super().__init__(opts, n)
        import qpsolvers

        self.qpsolvers = qpsolvers
        self.directions, self.scale = polyhedral_directions(opts.facets)
        self._g_pattern = CscCache()

    @classmethod
    def installed(cls) -> bool:
        if importlib.util.find_spec("qpsolvers") is None:
            return False
        import qpsolvers

        return cls.sub in qpsolvers.available_solvers

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> QPSolution:
        nz = prog.nz
        poly = polytope_block(prog, self.directions, self.scale)
        ineq = stack_blocks([prog.ineq, poly])
        G: Any
        G, _ = self._g_pattern.csc(prog.key, ineq, nz)
        P: Any = sp.csc_matrix((prog.p, np.arange(nz), np.arange(nz + 1)), shape=(nz, nz))
        A: Any = prog.eq.csc(nz) if prog.eq.nrows else None
        b = prog.eq.rhs if prog.eq.nrows else None
        if self.sub in DENSE_ONLY:
            P, G = P.toarray(), G.toarray()
            A = A.toarray() if A is not None else None
        problem = self.qpsolvers.Problem(P, prog.q, G, ineq.rhs, A, b)
        init = x0 if (x0 is not None and x0.shape[0] == nz and self.warm_start) else None
        tol = max(self.opts.tolerance, 1e-12)
        kwargs: dict[str, Any] = _SETTINGS[self.sub](tol) if self.sub in _SETTINGS else {}
        if self.opts.time_limit is not None:
            kwargs["time_limit"] = float(self.opts.time_limit)
        with warnings.catch_warnings():  # infeasibility is reported through sol.found
            warnings.simplefilter("ignore")
            sol = self.qpsolvers.solve_problem(problem, solver=self.sub, initvals=init,
                                               **kwargs)
        if not sol.found or sol.x is None:
            if self.catches_sigint:
                check_interrupt(_status(sol.extras), self.name)
            raise SolveFailure("no solution found")
        return QPSolution(np.asarray(sol.x, dtype=float), self.name)


#: Solvers that install their own SIGINT handler while they run.
CATCH_SIGINT = frozenset({"osqp", "scs"})


def _status(extras: Any) -> object:
    """The solver's own status in qpsolvers' ``Solution.extras`` (OSQP: ``info.status``,
    SCS: ``status``)."""
    if isinstance(extras, dict):
        info = extras.get("info")
        return getattr(info, "status", None) or extras.get("status")
    return None


def qpsolvers_adapter(sub: str) -> type[QpsolversAdapter]:
    """The adapter class of qpsolvers' solver ``sub`` (``qpsolvers:sub``)."""
    return type(f"Qpsolvers_{sub}", (QpsolversAdapter,), {
        "name": f"qpsolvers:{sub}", "sub": sub,
        "time_limit": sub == "osqp",
        "settable_tolerance": sub not in FIXED_TOLERANCE,
        "warm_start": sub in WARM_STARTED,
        "catches_sigint": sub in CATCH_SIGINT,
        "__doc__": f"qpsolvers' {sub!r} with the inscribed speed polytopes.",
    })
