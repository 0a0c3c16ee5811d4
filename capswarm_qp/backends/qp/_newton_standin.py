"""Stand-in for ``dual_newton/batch.py`` (the lead's batched kernel, landing later): the
same interface, one :func:`solve_dual_newton` call per swarm. Deleted when it lands."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..balls import VelocitySets
from .dual_newton import solve_dual_newton


@dataclass
class BatchDualNewton:
    x: NDArray[np.float64]
    lam: NDArray[np.float64]
    iterations: NDArray[np.intp]
    converged: NDArray[np.bool_]
    infeasible: NDArray[np.bool_]
    residual: NDArray[np.float64]


def solve_dual_newton_batch(J: NDArray[np.float64], task: NDArray[np.float64],
                            u: NDArray[np.float64], sets: VelocitySets,
                            lam0: NDArray[np.float64] | None = None,
                            weight: float | None = None, weighted_rows: int | None = None,
                            tol: float = 1e-12, max_iter: int = 60, ridge: float = 1e-12,
                            deadline: float | None = None) -> BatchDualNewton:
    B, m = task.shape
    out = BatchDualNewton(np.zeros(u.shape), np.zeros((B, m)), np.zeros(B, dtype=np.intp),
                          np.zeros(B, dtype=bool), np.zeros(B, dtype=bool), np.zeros(B))
    for b in range(B):
        s = None
        if sets.center is not None and sets.rate is not None:
            s = VelocitySets(sets.radius[b], sets.center[b], sets.rate[b])
        r = solve_dual_newton(J[b], task[b], u[b], sets.radius[b],
                              lam0=None if lam0 is None else lam0[b], weight=weight, tol=tol,
                              max_iter=max_iter, ridge=ridge, weighted_rows=weighted_rows,
                              sets=s, deadline=deadline)
        out.x[b], out.lam[b], out.iterations[b] = r.x, r.lam, r.iterations
        out.converged[b], out.infeasible[b], out.residual[b] = r.converged, r.infeasible, \
            r.residual
    return out
