"""The dual Newton active-set loop over hard distance rows
(``capswarm_qp/backends/qp/dual_newton/rows.py``) called directly: its answer against
cvxpy's Clarabel on the same inequality program, the rounds it counts, its round cap, its
deadline and its warm start."""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np
import pytest

from capswarm_qp.backends.qp.dual_newton.rows import solve_dual_newton_rows
from capswarm_qp.geometry.distance import DistanceRows

W = 0.8  # the weighted formulation: min |x - u|^2 + W |J x - t|^2


def scene(bound_pair: float = -0.5, bound_wall: float = -0.1
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, DistanceRows]:
    """Three units, one objective row. Units 1 and 0 head at each other (a pair row with
    i = 1, j = 0: unit 0 is the second unit of its row), unit 2 heads into a wall (a row
    with no second unit, j = -1); both rows are violated by the answer without them."""
    rng = np.random.default_rng(4)
    J = 0.3 * rng.normal(size=(1, 9))
    task = np.array([0.2])
    u = np.array([[1.0, 0.2, 0.0], [-1.0, 0.0, 0.1], [0.0, -1.0, 0.0]])
    r = np.full(3, 2.0)
    rows = DistanceRows(i=np.array([1, 2]), j=np.array([0, -1]),
                        kind=np.array([0, 1], dtype=np.int8), other=np.array([0, 0]),
                        normal=np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                        gap=np.array([0.3, 0.2]), bound=np.array([bound_pair, bound_wall]))
    return J, task, u, r, rows


def clarabel(J: np.ndarray, task: np.ndarray, u: np.ndarray, r: np.ndarray,
             rows: DistanceRows) -> np.ndarray:
    x = cp.Variable((u.shape[0], 3))
    flat = cp.reshape(x, (3 * u.shape[0],), order="C")
    cons = [cp.norm(x[i]) <= r[i] for i in range(u.shape[0])]
    for k in range(rows.count):
        diff = x[rows.i[k]] - (x[rows.j[k]] if rows.j[k] >= 0 else 0.0)
        cons.append(rows.normal[k] @ diff >= rows.bound[k])
    cp.Problem(cp.Minimize(cp.sum_squares(x - u) + W * cp.sum_squares(J @ flat - task)),
               cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                           tol_feas=1e-12)
    return np.asarray(x.value)


def test_the_answer_is_the_inequality_program_s_and_takes_two_rounds() -> None:
    J, task, u, r, rows = scene()
    free = solve_dual_newton_rows(J, task, u, r, DistanceRows.empty(), weight=W)
    assert (rows.values(free.result.x) < rows.bound - 0.1).all()  # both rows violated
    res = solve_dual_newton_rows(J, task, u, r, rows, weight=W)
    assert res.converged and res.result.converged
    np.testing.assert_array_equal(res.active, [0, 1])
    assert res.outer == 2  # one round without rows, one with both
    np.testing.assert_allclose(rows.values(res.result.x), rows.bound, atol=1e-9)
    np.testing.assert_allclose(res.result.x, clarabel(J, task, u, r, rows), atol=1e-6)
    assert (res.result.lam[1:] <= 0).all()  # pushing rows: nu <= 0 (KKT)


def test_a_row_that_pulls_leaves_the_active_set() -> None:
    """Units 0 and 1 head at each other along x; row 0 keeps x_1 - x_0 >= -0.5, row 1
    (a wall for unit 0) keeps x_0 <= 0.6. Both are violated without rows; with both as
    equalities the wall row holds unit 0 out at 0.6 (its multiplier pulls, nu > 0), so
    it is dropped, and the answer has the pair row alone active (x_0 ~ 0.25): 3 rounds."""
    J, task, u, r, _ = scene()
    u = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    rows = DistanceRows(i=np.array([1, 0]), j=np.array([0, -1]),
                        kind=np.array([0, 1], dtype=np.int8), other=np.array([0, 0]),
                        normal=np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]),
                        gap=np.array([0.3, 0.2]), bound=np.array([-0.5, -0.6]))
    free = solve_dual_newton_rows(J, task, u, r, DistanceRows.empty(), weight=W)
    assert (rows.values(free.result.x) < rows.bound).all()
    res = solve_dual_newton_rows(J, task, u, r, rows, weight=W)
    assert res.converged and res.outer == 3
    np.testing.assert_array_equal(res.active, [0])
    values = rows.values(res.result.x)
    assert abs(values[0] + 0.5) <= 1e-9 and values[1] > -0.6 + 0.2
    np.testing.assert_allclose(res.result.x, clarabel(J, task, u, r, rows), atol=1e-6)


def test_the_round_cap_and_the_deadline_end_the_loop_unconverged() -> None:
    J, task, u, r, rows = scene()
    one = solve_dual_newton_rows(J, task, u, r, rows, weight=W, max_outer=1)
    # the rows it found violated, with no round left to solve with them
    assert not one.converged and one.outer == 1 and one.active.tolist() == [0, 1]
    two = solve_dual_newton_rows(J, task, u, r, rows, weight=W, max_outer=2)
    assert two.converged and two.outer == 2
    late = solve_dual_newton_rows(J, task, u, r, rows, weight=W,
                                  deadline=time.perf_counter() - 1.0)
    assert not late.converged and not late.result.converged and late.outer == 1
    assert late.result.iterations == 0


@pytest.mark.parametrize("weight", [None, W])
def test_a_warm_start_at_the_answer_takes_no_newton_step(weight: float | None) -> None:
    """Rows far from binding (one round): started from its own multipliers, the solve
    takes no Newton step; from zeros it takes some."""
    J, task, u, r, rows = scene(bound_pair=-5.0, bound_wall=-5.0)
    cold = solve_dual_newton_rows(J, task, u, r, rows, weight=weight)
    assert cold.converged and cold.outer == 1 and cold.result.iterations >= 1
    warm = solve_dual_newton_rows(J, task, u, r, rows, weight=weight, lam0=cold.result.lam)
    assert warm.converged and warm.result.iterations == 0
    np.testing.assert_allclose(warm.result.x, cold.result.x, atol=1e-12)
