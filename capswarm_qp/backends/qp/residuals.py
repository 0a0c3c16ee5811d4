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
        task: |J x - task| (2-norm) [1/s].
        rows: Largest violation of ``ineq z <= ineq.rhs`` [m/s] (0 when none).
        cone: Largest relative excess over the velocity sets, max_i |x_i| / vmax_i - 1
            (and |x_i - c_i| / s_i - 1 with rate limits) [-] (<= 0 inside).
        residual_bound: |R x - r0| - r_max [1/s] (0 without the bound).
    """

    equality: float = 0.0
    task: float = 0.0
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
    """The residuals of ``z`` for ``prog`` (no judgement), from the program's structure
    (J, the rows, the slacks) rather than its sparse blocks, which a structure-exploiting
    solver never needs to assemble; ``tests/test_building_blocks.py`` checks that both
    give the same numbers."""
    res = Residuals()
    nx, ne = prog.nx, prog.ne
    x = z[:nx]
    if prog.J.shape[0]:
        Jx = prog.J @ x
        err = Jx - prog.task
        res.task = float(np.sqrt(err @ err))
        if prog.R is None:
            res.equality = float(np.abs(err - z[nx:nx + ne] if ne else err).max())
    rows = prog.rows
    if rows.count:
        x3 = x.reshape(-1, 3)
        slack = np.zeros(rows.count)
        s = z[nx + ne:]
        slack[prog.relax] = s
        res.rows = float(max(np.max(rows.bound - slack - rows.values(x3), initial=0.0),
                             np.max(-s, initial=0.0),
                             np.max(s - rows.bound[prog.relax] + rows.floors[prog.relax],
                                    initial=0.0)))
    x3 = x.reshape(-1, 3)
    if x3.shape[0]:
        res.cone = float((np.sqrt(np.einsum("na,na->n", x3, x3)) / prog.vmax).max()) - 1.0
        if prog.rate_center is not None:
            res.cone = max(res.cone, prog.sets.excess(x3))
    if prog.R is not None and prog.r0 is not None:
        if prog.R is prog.J and prog.r0 is prog.task:  # as assembled: reuse J x - task
            res.residual_bound = res.task - prog.r_max
        else:
            r = prog.R @ x - prog.r0
            res.residual_bound = float(np.sqrt(r @ r)) - prog.r_max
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
    if z.shape != (prog.nz,) or not np.isfinite(z).all():
        raise SolveFailure("non-finite or mis-shaped solution")
    res = measure(prog, z)
    solution.residuals = res
    if res.equality > tolerance * max(1.0, float(np.abs(prog.task).max(initial=0.0))):
        raise SolveFailure(f"equality residual {res.equality:.2e}")
    if res.rows > tolerance * max(1.0, float(np.abs(prog.rows.bound).max(initial=0.0))):
        raise SolveFailure(f"row violation {res.rows:.2e}")
    if res.cone > tolerance:
        raise SolveFailure("speed cone violated")
    if prog.R is not None and res.residual_bound > prog.r_max * tolerance + tolerance:
        raise SolveFailure(f"task residual {res.residual_bound + prog.r_max:.3e} above the "
                           f"stage-1 bound")
