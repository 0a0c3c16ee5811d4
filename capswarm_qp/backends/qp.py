"""The step posed as an optimisation problem over qdot: strict and weighted formulations.

Formulation document: ``formulations/qp.md``.

Variables z = [x, e, s]: x = qdot (3n, unit-major), e = J x - task (m, only where the
task is a cost), s >= 0 slacks of the distance rows that start inside d_safe.

strict, stage 2 (tried first): min |x - u|^2            s.t. J x = task,  C
strict, stage 1 (if infeasible): min |e|^2 + eps |x|^2   s.t. J x - e = task, C
        then stage 2 with |J x - task| <= r_1 (1 + 1e-9) + 1e-12 (SOC solvers) or
        J x = J x_1 (QP-only solvers)
weighted:                        min w |e|^2 + |x - u|^2 s.t. J x - e = task, C

C: speed cones |x_i| <= vmax_i (exact second-order cones in Clarabel and cvxpy, inscribed
polytopes for QP-only solvers) and distance rows n . (x_i - x_j) >= b_k - s_k,
0 <= s_k <= max(b_k, 0), penalised by W sum(s) (so x = 0 is always feasible: nobody is
ever commanded deeper into a violation).

The closed form is tried first: when it meets every constraint it is the answer
(``stage = "closed_form"``) and no solver runs.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..cones import polyhedral_directions
from ..distance import DistanceRows
from ..errors import OptionError
from ..linalg import RowSpace
from ..scenario import ControllerSettings
from ..solution import StepSolution
from ..step import StepProblem
from .pinv import clip_speeds, solve_pinv

FORMULATIONS = ("strict", "weighted")
EXACT_SOLVERS = ("clarabel", "cvxpy")
#: Solvers that honour ``time_limit`` (per solve).
TIME_LIMIT_SOLVERS = ("clarabel", "cvxpy", "osqp", "qpsolvers:osqp")
#: Solvers whose tolerances are fixed (``tolerance`` cannot be set): dual-newton stops at
#: |grad| <= 1e-12 (relative); the others have no tolerance setting through qpsolvers.
FIXED_TOLERANCE_SOLVERS = ("dual-newton", "qpsolvers:daqp", "qpsolvers:quadprog",
                           "qpsolvers:highs")
#: Solvers with an adapter of their own (the others go through qpsolvers).
OWN_SOLVERS = ("clarabel", "cvxpy", "osqp", "dual-newton")
#: Largest swarm the cvxpy path accepts (its DPP compilation of a dense J explodes).
CVXPY_MAX_UNITS = 200


@dataclass(frozen=True)
class QPOptions:
    """Options of the qp backend (see ``formulations/qp.md``).

    Attributes:
        formulation: ``"strict"`` (lexicographic) or ``"weighted"``.
        solver: ``"clarabel"``, ``"cvxpy"`` or a qpsolvers solver name.
        distance_constraints: Add the distance rows.
        facets: Facets of the inscribed speed polytope for QP-only solvers.
        weight: w of the weighted formulation [-].
        slack_penalty: W, linear cost of each unit of slack [s/m].
        regularization: eps of stage 1 [-].
        tolerance: Solver tolerance (gap and feasibility) [-].
        check_tolerance: Accepted residual of our own checks, relative to the data [-].
        time_limit: Per-solve time limit [s] (None: none).
        fallback: Solvers tried, in order, after the chosen one fails; then the pinv law.
        closed_form_shortcut: Return the formulation's closed form without solving when
            it already meets every constraint (provably optimal then).
    """

    formulation: str = "strict"
    solver: str = "clarabel"
    distance_constraints: bool = True
    facets: int = 32
    weight: float = 1e6
    slack_penalty: float = 1e4
    regularization: float = 1e-9
    tolerance: float = 1e-10
    check_tolerance: float = 1e-6
    time_limit: float | None = None
    fallback: tuple[str, ...] = ("clarabel",)
    closed_form_shortcut: bool = True


class SolveFailure(Exception):
    """A solver did not deliver a usable answer (raised internally, never escapes)."""


# ----------------------------------------------------------------------------- data
@dataclass
class Block:
    """A sparse matrix as triplets (rows, cols, vals) with ``nrows`` rows, and a
    right-hand side. The triplet order depends only on the problem's structure, so the
    CSC permutation can be cached between steps (see :class:`CscCache`)."""

    rows: NDArray[np.intp]
    cols: NDArray[np.intp]
    vals: NDArray[np.float64]
    nrows: int
    rhs: NDArray[np.float64]

    def matvec(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.bincount(self.rows, weights=self.vals * z[self.cols], minlength=self.nrows)

    def csc(self, ncols: int) -> sp.csc_matrix:
        return sp.csc_matrix((self.vals, (self.rows, self.cols)), shape=(self.nrows, ncols))

    @staticmethod
    def empty() -> Block:
        z = np.zeros(0, dtype=np.intp)
        return Block(z, z, np.zeros(0), 0, np.zeros(0))


def _stack(blocks: list[Block]) -> Block:
    offsets = np.cumsum([0] + [b.nrows for b in blocks[:-1]])
    return Block(np.concatenate([b.rows + o for b, o in zip(blocks, offsets, strict=True)]),
                 np.concatenate([b.cols for b in blocks]),
                 np.concatenate([b.vals for b in blocks]),
                 int(sum(b.nrows for b in blocks)), np.concatenate([b.rhs for b in blocks]))


class CscCache:
    """CSC arrays of a triplet pattern, computed once per pattern key."""

    def __init__(self) -> None:
        self._key: Any = None
        self._perm: NDArray[np.intp] | None = None
        self._indices: NDArray[np.int64] | None = None
        self._indptr: NDArray[np.int64] | None = None

    def csc(self, key: Any, blk: Block, ncols: int) -> tuple[sp.csc_matrix, bool]:
        """The CSC matrix of ``blk`` and whether its pattern equals the previous one."""
        same = key == self._key and self._perm is not None
        if not same:
            perm = np.lexsort((blk.rows, blk.cols))
            self._perm = perm
            self._indices = blk.rows[perm].astype(np.int64)
            self._indptr = np.concatenate(
                [[0], np.cumsum(np.bincount(blk.cols, minlength=ncols))]).astype(np.int64)
            self._key = key
        data = blk.vals[self._perm]
        mat = sp.csc_matrix((data, self._indices, self._indptr), shape=(blk.nrows, ncols))
        return mat, same


def _dense_block(M: NDArray[np.float64], col0: int = 0, sign: float = 1.0) -> Block:
    r, c = M.shape
    return Block(np.repeat(np.arange(r), c), np.tile(np.arange(col0, col0 + c), r),
                 sign * M.ravel(), r, np.zeros(r))


@dataclass
class Program:
    """min 1/2 z' diag(p) z + q' z  s.t.  eq z = eq.rhs,  ineq z <= ineq.rhs,
    |x_i| <= vmax_i, and optionally |R x - r0| <= r_max (the stage-2 residual bound)."""

    n: int
    nx: int
    ne: int
    ns: int
    p: NDArray[np.float64]
    q: NDArray[np.float64]
    eq: Block
    ineq: Block
    vmax: NDArray[np.float64]
    R: NDArray[np.float64] | None = None
    r0: NDArray[np.float64] | None = None
    r_max: float = 0.0
    key: tuple[Any, ...] = ()

    @property
    def nz(self) -> int:
        return self.nx + self.ne + self.ns


def build_program(problem: StepProblem, rows: DistanceRows, kind: str, opts: QPOptions,
                  residual: tuple[float, Any] | None = None,
                  task: NDArray[np.float64] | None = None) -> Program:
    """Assemble one solve: ``kind`` is ``"stage2"``, ``"stage1"`` or ``"weighted"``.

    ``residual = (r_max, None)`` replaces J x = task in stage 2 by |J x - task| <= r_max;
    ``task`` overrides the right-hand side of J x = task (stage 2 pinned to J x_1).
    """
    n, m = problem.n, problem.m
    nx = 3 * n
    J = problem.J
    rhs = problem.task if task is None else task
    u = problem.u.reshape(-1)
    ne = 0 if kind == "stage2" else m
    relax = np.flatnonzero(rows.bound > 0.0)
    ns = relax.size
    nz = nx + ne + ns
    p = np.empty(nz)
    q = np.zeros(nz)
    if kind == "stage1":
        p[:nx] = 2.0 * opts.regularization
        p[nx:nx + ne] = 2.0
    else:
        p[:nx] = 2.0
        q[:nx] = -2.0 * u
        if kind == "weighted":
            p[nx:nx + ne] = 2.0 * opts.weight
    p[nx + ne:] = 2.0 * opts.regularization
    q[nx + ne:] = opts.slack_penalty

    if residual is not None:
        eq = Block.empty()
    else:
        eq = _dense_block(J)
        if ne:
            eq = _stack([eq])
            eq.rows = np.concatenate([eq.rows, np.arange(m)])
            eq.cols = np.concatenate([eq.cols, nx + np.arange(m)])
            eq.vals = np.concatenate([eq.vals, -np.ones(m)])
        eq.rhs = rhs.astype(float).copy()

    parts: list[Block] = []
    k = rows.count
    if k:
        # -n . (x_i - x_j) - s <= -b
        ri = np.repeat(np.arange(k), 3)
        ci = (3 * rows.i[:, None] + np.arange(3)).reshape(-1)
        vi = -rows.normal.reshape(-1)
        has_j = np.flatnonzero(rows.j >= 0)
        rj = np.repeat(has_j, 3)
        cj = (3 * rows.j[has_j][:, None] + np.arange(3)).reshape(-1)
        vj = rows.normal[has_j].reshape(-1)
        parts.append(Block(np.concatenate([ri, rj, relax]),
                           np.concatenate([ci, cj, nx + ne + np.arange(ns)]),
                           np.concatenate([vi, vj, -np.ones(ns)]), k, -rows.bound))
    if ns:
        cs = nx + ne + np.arange(ns)
        parts.append(Block(np.arange(ns), cs, -np.ones(ns), ns, np.zeros(ns)))
        parts.append(Block(np.arange(ns), cs, np.ones(ns), ns, rows.bound[relax].copy()))
    ineq = _stack(parts) if parts else Block.empty()
    prog = Program(n=n, nx=nx, ne=ne, ns=ns, p=p, q=q, eq=eq, ineq=ineq,
                   vmax=problem.max_speed.astype(float))
    if residual is not None:
        prog.R, prog.r0, prog.r_max = J, problem.task, float(residual[0])
    prog.key = (kind, residual is not None, n, m, ns, k,
                rows.i.tobytes(), rows.j.tobytes(), relax.tobytes())
    return prog


# ----------------------------------------------------------------------------- solvers
class ClarabelAdapter:
    """Clarabel's own Python API with exact second-order cones.

    The solver object is kept between steps and its values updated in place
    (``solver.update``) while the sparsity pattern is unchanged; otherwise rebuilt.
    """

    name = "clarabel"

    def __init__(self, opts: QPOptions) -> None:
        import clarabel

        self._clarabel = clarabel
        self.opts = opts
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

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> NDArray[np.float64]:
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
        if prog.R is not None:
            m = prog.R.shape[0]
            res = _dense_block(prog.R, sign=-1.0)
            res.rows = res.rows + 1
            res.nrows = m + 1
            res.rhs = np.concatenate([[prog.r_max], -prog.r0])
            blocks.append(res)
            cones.append(cl.SecondOrderConeT(m + 1))
        full = _stack(blocks)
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
        # pass (QPBackend._check); anything else is a failure
        if status not in ("Solved", "AlmostSolved"):
            self._solver = None
            raise SolveFailure(f"clarabel status {status}")
        return np.asarray(sol.x, dtype=float)


class CvxpyAdapter:
    """cvxpy with exact cones, each problem shape compiled once with Parameters (DPP)."""

    name = "cvxpy"

    def __init__(self, opts: QPOptions, n: int) -> None:
        if n > CVXPY_MAX_UNITS:
            raise OptionError(f"solver 'cvxpy' is limited to {CVXPY_MAX_UNITS} units (its "
                              f"compilation of a dense J grows too fast), got {n}: use "
                              f"'clarabel'")
        import cvxpy as cp

        self.cp = cp
        self.opts = opts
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

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> NDArray[np.float64]:
        cp = self.cp
        shape_key = prog.key[:6]
        if shape_key not in self._cache:
            self._cache[shape_key] = self._compile(prog)
        problem, par, z = self._cache[shape_key]
        par["sqrt_p"].value = np.sqrt(prog.p)
        par["q"].value = prog.q
        if prog.eq.nrows:
            par["Aeq"].value = prog.eq.csc(prog.nz).toarray()
            par["beq"].value = prog.eq.rhs
        par["vmax"].value = prog.vmax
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
        return np.asarray(z.value, dtype=float)


def polytope_block(prog: Program, D: NDArray[np.float64], c: float) -> Block:
    """Rows D x_i <= c vmax_i for every unit (the inscribed speed polytopes)."""
    n, f = prog.n, D.shape[0]
    rr = np.repeat(np.arange(n * f), 3)
    cc = (3 * np.repeat(np.arange(n), f)[:, None] + np.arange(3)).reshape(-1)
    return Block(rr, cc, np.tile(D, (n, 1)).reshape(-1), n * f, np.repeat(c * prog.vmax, f))


class OsqpAdapter:
    """OSQP's own API with the inscribed polytopes: set up once per sparsity pattern,
    then ``update`` of the values and a warm start from the previous step."""

    name = "osqp"

    def __init__(self, opts: QPOptions) -> None:
        import osqp

        self.osqp = osqp
        self.opts = opts
        self.D, self.c = polyhedral_directions(opts.facets)
        self._pattern = CscCache()
        self._solver: Any = None
        self._key: Any = None
        self.rebuilds = 0

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> NDArray[np.float64]:
        if prog.R is not None:
            raise SolveFailure("internal: residual cone on a QP-only solver")
        nz = prog.nz
        poly = polytope_block(prog, self.D, self.c)
        full = _stack([prog.eq, prog.ineq, poly])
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
            raise SolveFailure(f"osqp status {res.info.status}")
        return np.asarray(res.x, dtype=float)


class QpsolversAdapter:
    """A QP-only solver through qpsolvers, with inscribed polyhedral speed sets."""

    DENSE_ONLY = ("daqp", "quadprog")

    def __init__(self, name: str, opts: QPOptions) -> None:
        import qpsolvers

        self.qpsolvers = qpsolvers
        self.sub = name
        self.name = f"qpsolvers:{name}"
        self.opts = opts
        self.D, self.c = polyhedral_directions(opts.facets)
        self._g_pattern = CscCache()

    def _settings(self) -> dict[str, Any]:
        tol = max(self.opts.tolerance, 1e-12)
        name = self.sub
        if name == "osqp":
            return {"eps_abs": tol, "eps_rel": tol, "polishing": True, "max_iter": 200000,
                    "verbose": False}
        if name == "proxqp":
            return {"eps_abs": tol, "eps_rel": 0.0, "verbose": False}
        if name == "piqp":
            return {"eps_abs": tol, "eps_rel": tol, "verbose": False}
        if name == "highs":
            return {"dual_feasibility_tolerance": 1e-9, "primal_feasibility_tolerance": 1e-9,
                    "output_flag": False, "log_to_console": False}
        if name == "clarabel":
            return {"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol}
        if name == "scs":
            return {"eps_abs": tol, "eps_rel": tol, "max_iters": 100000}
        return {}

    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> NDArray[np.float64]:
        if prog.R is not None:
            raise SolveFailure("internal: residual cone on a QP-only solver")
        nz = prog.nz
        poly = polytope_block(prog, self.D, self.c)
        ineq = _stack([prog.ineq, poly])
        G, _ = self._g_pattern.csc(prog.key, ineq, nz)
        P = sp.csc_matrix((prog.p, np.arange(nz), np.arange(nz + 1)), shape=(nz, nz))
        A = prog.eq.csc(nz) if prog.eq.nrows else None
        b = prog.eq.rhs if prog.eq.nrows else None
        if self.sub in self.DENSE_ONLY:
            P, G = P.toarray(), G.toarray()
            A = A.toarray() if A is not None else None
        problem = self.qpsolvers.Problem(P, prog.q, G, ineq.rhs, A, b)
        init = None
        if x0 is not None and x0.shape[0] == nz and self.sub in ("osqp", "proxqp", "scs"):
            init = x0
        kwargs = self._settings()
        if self.opts.time_limit is not None and self.sub == "osqp":
            kwargs["time_limit"] = float(self.opts.time_limit)
        with warnings.catch_warnings():  # infeasibility is reported through sol.found
            warnings.simplefilter("ignore")
            sol = self.qpsolvers.solve_problem(problem, solver=self.sub, initvals=init,
                                               **kwargs)
        if not sol.found or sol.x is None:
            raise SolveFailure("no solution found")
        return np.asarray(sol.x, dtype=float)


def available_solvers() -> list[str]:
    """Solvers usable with ``backend="qp"``: the exact cone paths, then qpsolvers' QP
    solvers that are installed."""
    out = ["dual-newton"]
    try:
        import clarabel  # noqa: F401

        out.append("clarabel")
    except ImportError:  # pragma: no cover - a dependency
        pass
    try:
        import cvxpy  # noqa: F401

        out.append("cvxpy")
    except ImportError:  # pragma: no cover - a dependency
        pass
    try:
        import osqp  # noqa: F401

        out.append("osqp")
    except ImportError:  # pragma: no cover - a dependency
        pass
    try:
        import qpsolvers

        out += [f"qpsolvers:{s}" for s in sorted(qpsolvers.available_solvers)]
    except ImportError:  # pragma: no cover - a dependency
        pass
    return out


def make_adapter(name: str, opts: QPOptions, n: int) -> Any:
    """The adapter for a solver name: ``clarabel``, ``cvxpy`` or ``qpsolvers:NAME``."""
    if name == "clarabel":
        return ClarabelAdapter(opts)
    if name == "cvxpy":
        return CvxpyAdapter(opts, n)
    if name == "osqp":
        return OsqpAdapter(opts)
    if name.startswith("qpsolvers:"):
        import qpsolvers

        sub = name.split(":", 1)[1]
        known = {a[: -len("_solve_problem")] for a in dir(qpsolvers.solvers)
                 if a.endswith("_solve_problem")}
        if sub not in qpsolvers.available_solvers:
            what = "is not installed" if sub in known else "is unknown"
            raise OptionError(f"solver {sub!r} {what} (available: "
                              f"{', '.join(available_solvers())})")
        return QpsolversAdapter(sub, opts)
    raise OptionError(f"unknown solver {name!r} (available: {', '.join(available_solvers())})")


def normalise_solver(name: str) -> str:
    """Accept bare qpsolvers names (``daqp``) as ``qpsolvers:daqp``; ``clarabel``,
    ``cvxpy`` and ``osqp`` name the adapters of their own."""
    if name in OWN_SOLVERS or name.startswith("qpsolvers:"):
        return name
    return f"qpsolvers:{name}"


# ----------------------------------------------------------------------------- backend
class QPBackend:
    """Solves step problems as optimisation problems (see module docstring)."""

    def __init__(self, n: int, settings: ControllerSettings, opts: QPOptions) -> None:
        if opts.formulation not in FORMULATIONS:
            raise OptionError(f"unknown formulation {opts.formulation!r} (expected one of: "
                              f"{', '.join(FORMULATIONS)})")
        if not (opts.weight > 0 and opts.slack_penalty > 0 and opts.facets >= 6):
            raise OptionError("weight and slack_penalty must be > 0 and facets >= 6")
        self.n = n
        self.settings = settings
        self.opts = opts
        names = [normalise_solver(opts.solver)]
        names += [normalise_solver(f) for f in opts.fallback if normalise_solver(f) not in names]
        if "dual-newton" in names[1:]:
            raise OptionError("dual-newton can only be the first solver, not a fallback")
        for name in names:
            if opts.time_limit is not None and name not in TIME_LIMIT_SOLVERS:
                raise OptionError(f"option 'time_limit' is not supported by solver {name!r} "
                                  f"(supported: {', '.join(TIME_LIMIT_SOLVERS)})")
            if opts.tolerance != QPOptions.tolerance and name in FIXED_TOLERANCE_SOLVERS:
                raise OptionError(f"option 'tolerance' cannot be set for solver {name!r} "
                                  f"(it uses its own fixed tolerances)")
        self.newton = names[0] == "dual-newton"
        if self.newton:
            names = names[1:] or ["clarabel"]
        self.chain = [make_adapter(name, opts, n) for name in names]
        self._last: NDArray[np.float64] | None = None
        self._lam: NDArray[np.float64] | None = None

    # -- checks ------------------------------------------------------------------
    def _cone_excess(self, x3: NDArray[np.float64], vmax: NDArray[np.float64]) -> float:
        return float(np.max(np.linalg.norm(x3, axis=1) / vmax - 1.0, initial=-1.0))

    def _check(self, prog: Program, z: NDArray[np.float64]) -> None:
        """Our own residual checks: never trust a solver's 'solved'."""
        if z is None:
            raise SolveFailure("no solution returned")
        z = np.asarray(z)
        if z.shape != (prog.nz,) or not np.all(np.isfinite(z)):
            raise SolveFailure("non-finite or mis-shaped solution")
        tol = self.opts.check_tolerance
        if prog.eq.nrows:
            scale_eq = max(1.0, float(np.abs(prog.eq.rhs).max()))
            eq = float(np.abs(prog.eq.matvec(z) - prog.eq.rhs).max())
            if eq > tol * scale_eq:
                raise SolveFailure(f"equality residual {eq:.2e}")
        if prog.ineq.nrows:
            viol = float(np.max(prog.ineq.matvec(z) - prog.ineq.rhs, initial=0.0))
            if viol > tol * max(1.0, float(np.abs(prog.ineq.rhs).max())):
                raise SolveFailure(f"row violation {viol:.2e}")
        x3 = z[: prog.nx].reshape(-1, 3)
        if self._cone_excess(x3, prog.vmax) > tol:
            raise SolveFailure("speed cone violated")
        if prog.R is not None:
            res = float(np.linalg.norm(prog.R @ z[: prog.nx] - prog.r0))
            if res > prog.r_max * (1.0 + tol) + tol:
                raise SolveFailure(f"task residual {res:.3e} above the stage-1 bound")

    # -- one solve with the fallback chain ---------------------------------------------
    def _solve(self, prog_for: Callable[[bool], Program], sol: StepSolution,
               x0: NDArray[np.float64] | None) -> NDArray[np.float64]:
        for k, adapter in enumerate(self.chain):
            exact = adapter.name in EXACT_SOLVERS
            prog = prog_for(exact)
            try:
                z = adapter.solve(prog, x0)
                self._check(prog, z)
                z = np.asarray(z, dtype=float)
            except SolveFailure as exc:
                sol.events.append(f"{adapter.name}: {exc}")
                sol.fallbacks = max(sol.fallbacks, k + 1)
                continue
            except Exception as exc:  # a solver that raises anything at all
                sol.events.append(f"{adapter.name} raised {type(exc).__name__}: {exc}")
                sol.fallbacks = max(sol.fallbacks, k + 1)
                continue
            sol.solver = adapter.name
            return z
        raise SolveFailure("; ".join(sol.events))

    # -- the step ----------------------------------------------------------------------
    def solve(self, problem: StepProblem, rows: DistanceRows) -> StepSolution:
        opts = self.opts
        n, m = problem.n, problem.m
        vmax = problem.max_speed
        if not opts.distance_constraints:
            rows = DistanceRows.empty()
        sol = StepSolution(qdot=np.zeros((n, 3)), rows=rows.count)
        rs = RowSpace(problem.J, self.settings.rcond)
        sol.rank, sol.inverse = rs.rank, rs.method
        u = problem.u.reshape(-1)
        unorm = float(np.linalg.norm(u))
        sol.null_ratio = float(np.linalg.norm(rs.project(u)) / unorm) if unorm > 0 else 1.0

        # closed form of the formulation without constraints
        if opts.formulation == "strict":
            cf = rs.pinv(problem.task) + rs.project(u) if m else u.copy()
            exact_task = rs.rank == m
        else:
            # (I + w J^T J)^-1 (u + w J^T task) = u + J^T (I/w + J J^T)^-1 (task - J u)
            J = problem.J
            K = J @ J.T + np.eye(m) / opts.weight
            try:
                cf = u + J.T @ np.linalg.solve(K, problem.task - J @ u)
                exact_task = True
            except np.linalg.LinAlgError:  # I/w below the rounding of a singular J J^T
                cf, exact_task = u.copy(), False
                sol.events.append("weighted closed form singular: shortcut skipped")
        cf3 = cf.reshape(n, 3)
        row_ok = rows.count == 0 or bool(
            np.all(rows.values(cf3) >= rows.bound - 1e-12 * (1 + np.abs(rows.bound))))
        if (opts.closed_form_shortcut and exact_task
                and np.all(np.linalg.norm(cf3, axis=1) <= vmax) and row_ok
                and np.all(np.isfinite(cf3))):
            sol.qdot, sol.stage, sol.solver = cf3, "closed_form", "closed_form"
            sol.task_residual = float(np.linalg.norm(problem.J @ cf - problem.task))
            self._last = None
            return sol

        if self.newton:
            if rows.count == 0 or not np.any(rows.bound > 0.0):
                done = self._solve_newton(problem, sol, rows)
                if done is not None:
                    return done
            else:
                sol.events.append(f"dual-newton: rows inside d_safe need slacks: "
                                  f"{self.chain[0].name} path")
        try:
            z = self._solve_formulation(problem, rows, sol)
        except SolveFailure:
            # every solver of the chain failed: the paper's law with radial clipping
            fb = solve_pinv(problem, self.settings)
            fb.events = sol.events + ["fallback: pinv law with radial clip"]
            fb.stage, fb.solver, fb.rows = "fallback_pinv", "pinv", rows.count
            fb.fallbacks = len(self.chain) + 1
            fb.status = "fallback" if fb.status == "ok" else f"fallback+{fb.status}"
            self._last = None
            return fb

        x3 = z[: 3 * n].reshape(n, 3)
        # remove the solver's tolerance-level cone excess (<= check_tolerance)
        x3, _ = clip_speeds(x3, vmax)
        sol.qdot = x3
        sol.task_residual = float(np.linalg.norm(problem.J @ x3.reshape(-1) - problem.task))
        relax = np.flatnonzero(rows.bound > 0.0)
        if relax.size:
            slack = np.maximum(rows.bound[relax] - rows.values(x3)[relax], 0.0)
            used = slack > 1e-9
            sol.relaxed = int(used.sum())
            sol.max_relaxation = float(slack.max(initial=0.0))
        self._last = z
        return sol

    def _solve_newton(self, problem: StepProblem, sol: StepSolution,
                      rows: DistanceRows) -> StepSolution | None:
        """The dual semismooth Newton path; None hands the step to the solver chain."""
        from .dual_newton import solve_dual_newton, solve_dual_newton_rows

        weighted = self.opts.formulation == "weighted"
        weight = self.opts.weight if weighted else None
        try:
            if rows.count:
                rr = solve_dual_newton_rows(problem.J, problem.task, problem.u,
                                            problem.max_speed, rows, lam0=self._lam,
                                            weight=weight)
                res = rr.result
                if not rr.converged:
                    sol.events.append(f"dual-newton: active set on {rows.count} rows did not "
                                      f"settle in {rr.outer} rounds: {self.chain[0].name} path")
                    self._lam = None
                    return None
                sol.events.append(f"dual-newton: {rr.active.size} of {rows.count} rows active "
                                  f"({rr.outer} rounds)")
                res.lam = res.lam[: problem.m]
            else:
                res = solve_dual_newton(problem.J, problem.task, problem.u, problem.max_speed,
                                        lam0=self._lam, weight=weight)
        except Exception as exc:  # never let a numerical failure escape the step
            sol.events.append(f"dual-newton raised {type(exc).__name__}: {exc}")
            sol.fallbacks = 1
            self._lam = None
            return None
        ok = res.converged and not res.infeasible and np.all(np.isfinite(res.x))
        if not ok:
            why = "task unattainable under the limits" if res.infeasible else "no convergence"
            sol.events.append(f"dual-newton: {why} after {res.iterations} steps: "
                              f"{self.chain[0].name} path")
            self._lam = None
            return None
        self._lam = res.lam
        sol.qdot = res.x
        sol.stage = "weighted" if weighted else "stage2"
        sol.solver = "dual-newton"
        sol.iterations = res.iterations
        sol.task_residual = res.residual
        return sol

    def _solve_formulation(self, problem: StepProblem, rows: DistanceRows,
                           sol: StepSolution) -> NDArray[np.float64]:
        opts = self.opts
        if opts.formulation == "weighted":
            sol.stage = "weighted"
            prog = build_program(problem, rows, "weighted", opts)
            return self._solve(lambda exact: prog, sol, self._last)
        # strict: stage 2 with J x = task first
        sol.stage = "stage2"
        prog2 = build_program(problem, rows, "stage2", opts)
        first_events = len(sol.events)
        try:
            return self._solve(lambda exact: prog2, sol, self._last)
        except SolveFailure:
            pass
        # the task is not attainable (or every solver failed): stage 1, then stage 2 on
        # the set of best-residual commands
        sol.events = sol.events[:first_events] + ["stage 2 with J x = task failed: stage 1"]
        sol.fallbacks = 0
        sol.stage = "stage1+2"
        prog1 = build_program(problem, rows, "stage1", opts)
        z1 = self._solve(lambda exact: prog1, sol, None)
        x1 = z1[: prog1.nx]
        r1 = float(np.linalg.norm(problem.J @ x1 - problem.task))
        stage1_solver = sol.solver

        def stage2_pinned(exact: bool) -> Program:
            if exact:
                return build_program(problem, rows, "stage2", opts,
                                     residual=(r1 * (1 + 1e-9) + 1e-12, None))
            return build_program(problem, rows, "stage2", opts, task=problem.J @ x1)

        try:
            z2 = self._solve(stage2_pinned, sol, None)
        except SolveFailure:
            sol.events.append("stage 2 after stage 1 failed: stage 1 answer used")
            sol.solver = stage1_solver
            z2 = np.concatenate([x1, z1[prog1.nx + prog1.ne:]])
        return z2
