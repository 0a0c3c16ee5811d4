"""Exact speed-cone projection by a semismooth Newton method on the m-dimensional dual.

Formulation document: ``formulations/dual_newton.md``; the adapter that puts it in the
solver chain is :mod:`capswarm_qp.backends.qp.solvers.dual_newton_`.

Strict stage 2 (no distance rows):  min |x - u|^2  s.t.  J x = task,  |x_i| <= r_i.
For a multiplier lam in R^m the minimiser of the Lagrangian is, unit by unit,

    x(lam) = Proj_balls(y),   y = u - J^T lam / 2,

the dual g(lam) is concave with gradient J x(lam) - task and generalised Hessian
-(1/2) J D J^T, D block-diagonal: I for a unit inside its ball, (r/|y|)(I - y y^T/|y|^2)
for a clipped one. Newton steps need only m x m systems:

    J D J^T = J diag(c) J^T - W diag(c) W^T,   c_i = min(1, r_i/|y_i|),
    W = [J_i y_i/|y_i|] over the clipped units,

O(n m^2) per iteration; nothing 3n x 3n or n x n is formed. The weighted formulation,
min |x - u|^2 + w |J x - task|^2, has the regularised dual with gradient
J x - lam/(2w) - task and Hessian -(1/2) J D J^T - I/(2w): always solvable.

Line search: on the directional derivative phi'(s) = grad(lam + s d) . d, which is
monotone (g is concave), not Armijo on g (which stalls by round-off once the gradient
is ~1e-9). A small relative ridge keeps J D J^T invertible when many units are clipped.

The iteration itself is :func:`.batch.solve_dual_newton_batch` (one set of kernels for
one swarm and for many); :func:`solve_dual_newton` is its batch of one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ...balls import VelocitySets
from .batch import solve_dual_newton_batch


@dataclass
class DualNewtonResult:
    """Answer of :func:`solve_dual_newton`.

    Attributes:
        x: Velocities ``(n, 3)`` [m/s] (inside every ball by construction).
        lam: Final multipliers ``(m,)``.
        iterations: Newton steps taken.
        converged: Whether |grad|_inf <= tol.
        infeasible: The test for an unattainable task fired (strict only).
        residual: |J x - task| [1/s].
    """

    x: NDArray[np.float64]
    lam: NDArray[np.float64]
    iterations: int
    converged: bool
    infeasible: bool
    residual: float


def solve_dual_newton(
    J: NDArray[np.float64],
    task: NDArray[np.float64],
    u: NDArray[np.float64],
    r: NDArray[np.float64],
    lam0: NDArray[np.float64] | None = None,
    weight: float | None = None,
    tol: float = 1e-12,
    max_iter: int = 60,
    ridge: float = 1e-12,
    weighted_rows: int | None = None,
    sets: VelocitySets | None = None,
    deadline: float | None = None,
) -> DualNewtonResult:
    """Semismooth Newton on the dual of the strict (``weight=None``) or weighted step.

    Args:
        J: Task Jacobian ``(m, 3n)``.
        task: Task ``(m,)`` [1/s].
        u: Secondary velocity ``(n, 3)`` [m/s].
        r: Speed limits ``(n,)`` [m/s].
        lam0: Warm start of the multipliers (e.g. the previous control step's).
        weight: w of the weighted formulation; None for the strict one.
        tol: Stop when |grad|_inf <= tol * max(1, |task|_inf).
        max_iter: Newton step cap.
        ridge: Relative ridge added to J D J^T (times its trace / m) when units are clipped.
        weighted_rows: With ``weight``, only the first this many rows carry the weight (the
            task rows); the others are hard equalities (active distance rows). Default: all.
        sets: The velocity sets when they are more than the speed balls of ``r`` (rate
            limits: the intersection with the rate balls, projected in closed form by
            :func:`capswarm_qp.backends.balls.project`).
        deadline: ``time.perf_counter()`` value after which no further Newton step is
            taken (the answer is then not converged).
    """
    m = J.shape[0]
    u3 = np.asarray(u, dtype=float).reshape(-1, 3)
    if sets is None:
        sets = VelocitySets(np.asarray(r, dtype=float))
    batched = VelocitySets(sets.radius[None],
                           None if sets.center is None else sets.center[None],
                           None if sets.rate is None else sets.rate[None])
    warm = None if lam0 is None or lam0.shape != (m,) else lam0[None]
    res = solve_dual_newton_batch(J[None], np.asarray(task, dtype=float)[None], u3[None],
                                  batched, lam0=warm, weight=weight, tol=tol,
                                  max_iter=max_iter, ridge=ridge,
                                  weighted_rows=weighted_rows, deadline=deadline)
    return DualNewtonResult(x=res.x[0], lam=res.lam[0], iterations=int(res.iterations[0]),
                            converged=bool(res.converged[0]),
                            infeasible=bool(res.infeasible[0]),
                            residual=float(res.residual[0]))
