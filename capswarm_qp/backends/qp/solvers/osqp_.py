"""OSQP through its own API with the inscribed speed polytopes: set up once per sparsity
pattern, then ``update`` of the values and a warm start from the previous step."""

from __future__ import annotations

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


class OsqpAdapter(SolverAdapter):
    """ADMM on the QP with polytope speed sets; warm-started, updated in place."""

    name = "osqp"
    module: ClassVar[str] = "osqp"
    exact_cones: ClassVar[bool] = False
    time_limit: ClassVar[bool] = True
    warm_start: ClassVar[bool] = True
    in_place_update: ClassVar[bool] = True
    catches_sigint: ClassVar[bool] = True

    def __init__(self, opts: QPOptions, n: int) -> None:
        super().__init__(opts, n)
        import osqp

        self.osqp = osqp
        self.directions, self.scale = polyhedral_directions(opts.facets)
        self._pattern = CscCache()
        self._solver: Any = None
        self.rebuilds = 0

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> QPSolution:
        nz = prog.nz
        poly = polytope_block(prog, self.directions, self.scale)
        full = stack_blocks([prog.eq, prog.ineq, poly])
        A, same = self._pattern.csc(prog.key, full, nz)
        lower = np.concatenate([prog.eq.rhs, np.full(prog.ineq.nrows + poly.nrows, -np.inf)])
        upper = full.rhs
        P = sp.csc_matrix((prog.p, np.arange(nz), np.arange(nz + 1)), shape=(nz, nz))
        if same and self._solver is not None:
            self._solver.update(q=prog.q, l=lower, u=upper, Px=prog.p, Ax=A.data)
        else:
            tol = max(self.opts.tolerance, 1e-12)
            settings: dict[str, Any] = {"verbose": False, "eps_abs": tol, "eps_rel": tol,
                                        "polishing": True, "max_iter": 100000,
                                        "warm_starting": True}
            if self.opts.time_limit is not None:
                settings["time_limit"] = float(self.opts.time_limit)
            self._solver = self.osqp.OSQP()
            self._solver.setup(P, prog.q, A, lower, upper, **settings)
            self.rebuilds += 1
        if x0 is not None and x0.shape[0] == nz:
            self._solver.warm_start(x=x0)
        res = self._solver.solve(raise_error=False)  # failures come back as a status
        if res.info.status_val != 1 or res.x is None:  # 1: solved
            self._solver = None
            check_interrupt(res.info.status, self.name)
            raise SolveFailure(f"osqp status {res.info.status}")
        return QPSolution(np.asarray(res.x, dtype=float), self.name,
                          iterations=int(res.info.iter))
