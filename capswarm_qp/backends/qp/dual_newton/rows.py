"""Distance rows in the dual Newton method: a primal active-set loop.

Formulation document: ``formulations/dual_newton.md`` (section "Distance rows").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ....geometry.distance import DistanceRows
from ...balls import VelocitySets
from .newton import DualNewtonResult, solve_dual_newton


@dataclass
class RowsResult:
    """Answer of :func:`solve_dual_newton_rows`: the Newton result plus the active set."""

    result: DualNewtonResult
    active: NDArray[np.intp]
    outer: int
    converged: bool


def _row_block(rows: DistanceRows, idx: NDArray[np.intp], n: int) -> NDArray[np.float64]:
    """Dense rows of normal . (x_i - x_j) for the row indices ``idx``: ``(len(idx), 3n)``."""
    G = np.zeros((idx.size, 3 * n))
    r = np.arange(idx.size)
    ii, jj, nn = rows.i[idx], rows.j[idx], rows.normal[idx]
    for a in range(3):
        G[r, 3 * ii + a] = nn[:, a]
        has = jj >= 0
        G[r[has], 3 * jj[has] + a] = -nn[has, a]
    return G


def solve_dual_newton_rows(
    J: NDArray[np.float64],
    task: NDArray[np.float64],
    u: NDArray[np.float64],
    r: NDArray[np.float64],
    rows: DistanceRows,
    lam0: NDArray[np.float64] | None = None,
    weight: float | None = None,
    max_outer: int = 25,
    tol: float = 1e-10,
    sets: VelocitySets | None = None,
    deadline: float | None = None,
) -> RowsResult:
    """The same projection with hard distance rows ``normal . (x_i - x_j) >= bound``.

    A primal active-set loop around :func:`solve_dual_newton`: the active rows are added
    to J as equalities; a row violated by the answer joins the active set, an active row
    whose multiplier has the wrong sign (nu > 0 in lam^T (G x - b), i.e. the row pulls
    instead of pushes) leaves it, one at a time. Stops when no row is violated and every
    active multiplier is <= 0 (the KKT conditions of the inequality problem). Past
    ``deadline`` (``time.perf_counter()``) the inner solve stops unconverged.
    """
    m = J.shape[0]
    n = r.shape[0]
    bound = rows.bound
    active = np.zeros(0, dtype=np.intp)
    lam_task = lam0
    last: DualNewtonResult | None = None
    for outer in range(1, max_outer + 1):
        G = _row_block(rows, active, n)
        JA = np.vstack([J, G]) if active.size else J
        tA = np.concatenate([task, bound[active]]) if active.size else task
        warm = None
        if lam_task is not None and lam_task.shape == (m,):
            warm = np.concatenate([lam_task, np.zeros(active.size)])
        if last is not None and last.lam.shape[0] >= m:
            prev = last.lam
            warm = np.concatenate([prev[:m], np.zeros(active.size)])
        res = solve_dual_newton(JA, tA, u, r, lam0=warm, weight=weight,
                                weighted_rows=m if weight is not None else None, sets=sets,
                                deadline=deadline)
        last = res
        if not res.converged or res.infeasible:
            return RowsResult(res, active, outer, False)
        vals = rows.values(res.x)
        scale = tol * max(1.0, float(np.abs(bound).max(initial=0.0)))
        violated = np.flatnonzero(vals < bound - scale)
        violated = np.setdiff1d(violated, active)
        if violated.size:
            active = np.union1d(active, violated)
            continue
        nu = res.lam[m:]
        if nu.size and float(nu.max()) > 1e-9 * max(1.0, float(np.abs(res.lam).max())):
            active = np.delete(active, int(np.argmax(nu)))
            continue
        return RowsResult(res, active, outer, True)
    assert last is not None
    return RowsResult(last, active, max_outer, False)
