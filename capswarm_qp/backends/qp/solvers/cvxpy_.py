"""cvxpy with exact cones (its Clarabel interface), each problem shape compiled once with
Parameters (DPP): the independent cross-check of the own-API adapters, limited in size
(compiling a dense m x 3n J as a Parameter took 37-46 s and 11-15 GB at n = 1000)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ....errors import OptionError, SolveFailure
from ....settings import QPOptions
from ..program import Program
from ..residuals import QPSolution
from .base import SolverAdapter


class CvxpyAdapter(SolverAdapter):
    """cvxpy + Clarabel, exact cones, residual cone; at most 200 units."""

    name = "cvxpy"
    module: ClassVar[str] = "cvxpy"
    exact_cones: ClassVar[bool] = True
    time_limit: ClassVar[bool] = True
    residual_cone: ClassVar[bool] = True
    max_units: ClassVar[int | None] = 200

    def __init__(self, opts: QPOptions, n: int) -> None:
        super().__init__(opts, n)
        assert self.max_units is not None
        if n > self.max_units:
            raise OptionError(f"solver 'cvxpy' is limited to {self.max_units} units (its "
                              f"compilation of a dense J grows too fast), got {n}: use "
                              f"'clarabel'")
        import cvxpy as cp

        self.cp = cp
        self._cache: dict[tuple[Any, ...], tuple[Any, dict[str, Any], Any]] = {}

    def _compile(self, prog: Program) -> tuple[Any, dict[str, Any], Any]:
        cp = self.cp
        z = cp.Variable(prog.nz)
        par = {
            "sqrt_p": cp.Parameter(prog.nz, nonneg=True),
            "q": cp.Parameter(prog.nz),
            "Aeq": cp.Parameter((max(prog.eq.nrows, 1), prog.nz)),
            "beq": cp.Parameter(max(prog.eq.nrows, 1)),
            "vmax": cp.Parameter(prog.n, nonneg=True),
        }
        x = z[: prog.nx]
        X = cp.reshape(x, (prog.n, 3), order="C")
        cons = [cp.SOC(par["vmax"], X, axis=1)]
        if prog.rate_center is not None:
            par["rate_c"] = cp.Parameter((prog.n, 3))
            par["rate_s"] = cp.Parameter(prog.n, nonneg=True)
            cons.append(cp.SOC(par["rate_s"], X - par["rate_c"], axis=1))
        if prog.eq.nrows:
            cons.append(par["Aeq"] @ z == par["beq"])
        if prog.ineq.nrows:
            par["G"] = cp.Parameter((prog.ineq.nrows, prog.nz))
            par["h"] = cp.Parameter(prog.ineq.nrows)
            cons.append(par["G"] @ z <= par["h"])
        if prog.R is not None:
            par["R"] = cp.Parameter(prog.R.shape)
            par["r0"] = cp.Parameter(prog.R.shape[0])
            par["r_max"] = cp.Parameter(nonneg=True)
            cons.append(cp.SOC(par["r_max"], par["R"] @ x - par["r0"]))
        obj = 0.5 * cp.sum_squares(cp.multiply(par["sqrt_p"], z)) + par["q"] @ z
        return cp.Problem(cp.Minimize(obj), cons), par, z

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> QPSolution:
        cp = self.cp
        shape_key = prog.key[:7]
        if shape_key not in self._cache:
            self._cache[shape_key] = self._compile(prog)
        problem, par, z = self._cache[shape_key]
        par["sqrt_p"].value = np.sqrt(prog.p)
        par["q"].value = prog.q
        if prog.eq.nrows:
            par["Aeq"].value = prog.eq.csc(prog.nz).toarray()
            par["beq"].value = prog.eq.rhs
        par["vmax"].value = prog.vmax
        if "rate_c" in par:
            par["rate_c"].value = prog.rate_center
            par["rate_s"].value = prog.rate_radius
        if "G" in par:
            par["G"].value = prog.ineq.csc(prog.nz).toarray()
            par["h"].value = prog.ineq.rhs
        if "R" in par:
            par["R"].value = prog.R
            par["r0"].value = prog.r0
            par["r_max"].value = prog.r_max
        tol = self.opts.tolerance
        kwargs: dict[str, Any] = {"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol,
                                  "max_iter": 200}
        if self.opts.time_limit is not None:
            kwargs["time_limit"] = float(self.opts.time_limit)
        try:
            problem.solve(solver=cp.CLARABEL, warm_start=False, **kwargs)
        except cp.error.SolverError as exc:
            raise SolveFailure(f"cvxpy: {exc}") from None
        if problem.status != cp.OPTIMAL or z.value is None:
            raise SolveFailure(f"cvxpy status {problem.status}")
        return QPSolution(np.asarray(z.value, dtype=float), self.name)
