"""A solver's answer and our own residual checks: :class:`QPSolution`, :func:`check`.

Formulation document: ``formulations/qp.md`` (section "Residual checks").

Never trust a solver's "solved": every answer, whichever adapter produced it, is checked
against the program it claims to solve, relative to the size of the data, before it is
used: the equality residual, the violation of the linear rows, the speed-ball excess and
the stage-2 residual bound.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ...errors import SolveFailure
from .program import Program


@dataclass
class Residuals:
    """Measured residuals of an answer (all relative to the data where stated).

    Attributes:
        equality: max |eq z - eq.rhs| [1/s] (0 without equalities).
        rows: Largest violation of ``ineq z <= ineq.rhs`` [m/s] (0 when none).
        cone: Largest relative speed excess max_i |x_i| / vmax_i - 1 [-] (<= 0 inside).
        residual_bound: |R x - r0| - r_max [1/s] (0 without the bound).
    """

    equality: float = 0.0
    rows: float = 0.0
    cone: float = -1.0
    residual_bound: float = 0.0


@dataclass
class QPSolution:
    """An adapter's answer to one program.

    Attributes:
        z: Primal solution ``(nz,)`` = [x, e, s].
        solver: Name of the adapter.
        iterations: Iterations reported by the solver (0 when unknown).
        residuals: Our own measurement (filled by :func:`check`).
        events: Notes for the step's diagnostics (e.g. an active set's size).
    """

    z: NDArray[np.float64]
    solver: str
    iterations: int = 0
    residuals: Residuals = field(default_factory=Residuals)
    events: list[str] = field(default_factory=list)


def measure(prog: Program, z: NDArray[np.float64]) -> Residuals:
    """The residuals of ``z`` for ``prog`` (no judgement)."""
    res = Residuals()
    if prog.eq.nrows:
        res.equality = float(np.abs(prog.eq.matvec(z) - prog.eq.rhs).max())
    if prog.ineq.nrows:
        res.rows = float(np.max(prog.ineq.matvec(z) - prog.ineq.rhs, initial=0.0))
    x3 = z[: prog.nx].reshape(-1, 3)
    res.cone = float(np.max(np.linalg.norm(x3, axis=1) / prog.vmax - 1.0, initial=-1.0))
    if prog.R is not None and prog.r0 is not None:
        res.residual_bound = float(np.linalg.norm(prog.R @ z[: prog.nx] - prog.r0)) - prog.r_max
    return res


def check(prog: Program, solution: QPSolution, tolerance: float) -> None:
    """Measure ``solution`` against ``prog`` and refuse it beyond ``tolerance``.

    Raises:
        SolveFailure: mis-shaped or non-finite z, or a residual above the tolerance
            (relative to the largest right-hand side, at least 1).
    """
    z = solution.z
    if z is None:
        raise SolveFailure("no solution returned")
    z = np.asarray(z)
    if z.shape != (prog.nz,) or not np.all(np.isfinite(z)):
        raise SolveFailure("non-finite or mis-shaped solution")
    res = measure(prog, z)
    solution.residuals = res
    if prog.eq.nrows and res.equality > tolerance * max(1.0, float(np.abs(prog.eq.rhs).max())):
        raise SolveFailure(f"equality residual {res.equality:.2e}")
    if prog.ineq.nrows and res.rows > tolerance * max(1.0, float(np.abs(prog.ineq.rhs).max())):
        raise SolveFailure(f"row violation {res.rows:.2e}")
    if res.cone > tolerance:
        raise SolveFailure("speed cone violated")
    if prog.R is not None and res.residual_bound > prog.r_max * tolerance + tolerance:
        raise SolveFailure(f"task residual {res.residual_bound + prog.r_max:.3e} above the "
                           f"stage-1 bound")
