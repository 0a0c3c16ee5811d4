"""Clarabel through its own Python API, with exact second-order cones.

The solver object is kept between steps and its values updated in place
(``solver.update``) while the sparsity pattern is unchanged; otherwise rebuilt.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ....errors import SolveFailure
from ....settings import QPOptions
from ..program import Block, CscCache, Program, dense_block, stack_blocks
from ..residuals import QPSolution
from .base import SolverAdapter


class ClarabelAdapter(SolverAdapter):
    """Interior point with exact cones; accepts every program, the residual cone too."""

    name = "clarabel"
    module: ClassVar[str] = "clarabel"
    exact_cones: ClassVar[bool] = True
    time_limit: ClassVar[bool] = True
    in_place_update: ClassVar[bool] = True
    residual_cone: ClassVar[bool] = True

    def __init__(self, opts: QPOptions, n: int) -> None:
        super().__init__(opts, n)
        import clarabel

        self._clarabel = clarabel
        self._pattern = CscCache()
        self._solver: Any = None
        self.rebuilds = 0

    def _settings(self) -> Any:
        s = self._clarabel.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False  # required for data updates
        s.input_sparse_dropzeros = False
        tol = self.opts.tolerance
        s.tol_gap_abs = tol
        s.tol_gap_rel = tol
        s.tol_feas = tol
        s.tol_ktratio = max(tol, 1e-8)
        s.max_iter = 200
        if self.opts.time_limit is not None:
            s.time_limit = float(self.opts.time_limit)
        return s

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> QPSolution:
        cl = self._clarabel
        n, nx, nz = prog.n, prog.nx, prog.nz
        # SOC rows: s = b - A x = (vmax_i, x_i) for each unit
        soc = Block(np.arange(4 * n).reshape(n, 4)[:, 1:].reshape(-1), np.arange(nx),
                    -np.ones(nx), 4 * n, np.zeros(4 * n))
        soc.rhs[0::4] = prog.vmax
        blocks = [prog.eq, prog.ineq, soc]
        cones = [cl.ZeroConeT(prog.eq.nrows)] if prog.eq.nrows else []
        if prog.ineq.nrows:
            cones.append(cl.NonnegativeConeT(prog.ineq.nrows))
        cones += [cl.SecondOrderConeT(4)] * n
        if prog.rate_center is not None and prog.rate_radius is not None:
            # rate SOC rows: s = (s_i, x_i - c_i)
            rate = Block(soc.rows.copy(), soc.cols.copy(), soc.vals.copy(), 4 * n,
                         np.zeros(4 * n))
            rate.rhs[0::4] = prog.rate_radius
            rate.rhs.reshape(n, 4)[:, 1:] = -prog.rate_center
            blocks.append(rate)
            cones += [cl.SecondOrderConeT(4)] * n
        if prog.R is not None and prog.r0 is not None:
            m = prog.R.shape[0]
            res = dense_block(prog.R, sign=-1.0)
            res.rows = res.rows + 1
            res.nrows = m + 1
            res.rhs = np.concatenate([[prog.r_max], -prog.r0])
            blocks.append(res)
            cones.append(cl.SecondOrderConeT(m + 1))
        full = stack_blocks(blocks)
        A, same = self._pattern.csc(prog.key, full, nz)
        P = sp.csc_matrix((prog.p, np.arange(nz), np.arange(nz + 1)), shape=(nz, nz))
        if same and self._solver is not None:
            self._solver.update(P=prog.p, q=prog.q, A=A.data, b=full.rhs)
        else:
            self._solver = cl.DefaultSolver(P, prog.q, A, full.rhs, cones, self._settings())
            self.rebuilds += 1
        sol = self._solver.solve()
        status = str(sol.status).replace("SolverStatus.", "")
        # AlmostSolved (reduced tolerances) is accepted only if our own residual checks
        # pass; anything else is a failure
        if status not in ("Solved", "AlmostSolved"):
            self._solver = None
            raise SolveFailure(f"clarabel status {status}")
        return QPSolution(np.asarray(sol.x, dtype=float), self.name,
                          iterations=int(sol.iterations))
