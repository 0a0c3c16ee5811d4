"""Conformance suite: every registered, installed solver adapter must pass it.

One set of tests per adapter (generated from the registry, as qpsolvers does):
equivalence with the closed form when nothing is active, its speed sets (exact balls meet
the exact projection; inscribed polytopes are never left), our residual checks accept
its answers, and an unattainable program is reported as a failure, never answered.
"""

from __future__ import annotations

import numpy as np
import pytest

from capswarm_qp.backends.pinv import solve_pinv
from capswarm_qp.backends.qp.assembly import stage2_program, weighted_program
from capswarm_qp.backends.qp.residuals import check
from capswarm_qp.backends.qp.solvers import SOLVERS, SolverAdapter, available_solvers
from capswarm_qp.backends.qp.speed_sets import polyhedral_directions
from capswarm_qp.errors import SolveFailure
from capswarm_qp.geometry.distance import DistanceRows
from capswarm_qp.settings import QPOptions
from capswarm_qp.testing import Family, dykstra, paper_command

INSTALLED = available_solvers()
EMPTY = DistanceRows.empty()


def adapter(name: str, n: int) -> SolverAdapter:
    return SOLVERS[name](QPOptions(solver=name), n)


def test_registry_covers_every_installed_qpsolvers_solver() -> None:
    import qpsolvers

    for sub in qpsolvers.available_solvers:
        assert f"qpsolvers:{sub}" in INSTALLED
    assert {"dual-newton", "clarabel", "cvxpy", "osqp"} <= set(INSTALLED)


@pytest.mark.parametrize("name", INSTALLED)
def test_nothing_active_equals_the_closed_form(free_family: Family, name: str) -> None:
    worst = 0.0
    for sc, prob in free_family[:40]:
        a = adapter(name, prob.n)
        prog = stage2_program(prob, EMPTY, a.opts)
        answer = a.solve(prog, None)
        check(prog, answer, a.opts.check_tolerance)  # our residual checks accept it
        ref = solve_pinv(prob, sc.controller).qdot
        worst = max(worst, float(np.abs(answer.z[: prog.nx].reshape(-1, 3) - ref).max()))
    assert worst <= (1e-7 if a.exact_cones else 1e-5)


@pytest.mark.parametrize("name", INSTALLED)
def test_speed_sets(binding_family: Family, name: str) -> None:
    """Exact adapters meet the exact projection (Dykstra); polytope adapters stay inside
    their inscribed polytopes, hence inside the balls, and are never better than exact."""
    checked = 0
    for _sc, prob in binding_family[:12]:
        a = adapter(name, prob.n)
        prog = stage2_program(prob, EMPTY, a.opts)
        try:
            answer = a.solve(prog, None)
        except SolveFailure:
            if a.exact_cones:
                raise
            continue  # the polytope can make the task unattainable: reported, not answered
        check(prog, answer, a.opts.check_tolerance)
        x = answer.z[: prog.nx].reshape(-1, 3)
        exact = dykstra(prob.J, prob.task, paper_command(prob), prob.max_speed)
        scale = max(1.0, float(np.abs(exact).max()))
        if a.exact_cones:
            assert np.abs(x.reshape(-1) - exact).max() <= 1e-5 * scale
        else:
            D, s = polyhedral_directions(a.opts.facets)
            facet = x @ D.T  # (n, facets)
            assert np.all(facet <= s * prob.max_speed[:, None] * (1 + 1e-6) + 1e-9)
            f_x = float(np.sum((x - prob.u) ** 2))
            f_exact = float(np.sum((exact.reshape(-1, 3) - prob.u) ** 2))
            assert f_x >= f_exact * (1 - 1e-6)
        checked += 1
    assert checked >= (12 if a.exact_cones else 1)


@pytest.mark.parametrize("name", INSTALLED)
def test_weighted_program(free_family: Family, name: str) -> None:
    w = 1e4
    for _sc, prob in free_family[:10]:
        a = SOLVERS[name](QPOptions(solver=name, weight=w, formulation="weighted"), prob.n)
        prog = weighted_program(prob, EMPTY, a.opts)
        answer = a.solve(prog, None)
        check(prog, answer, a.opts.check_tolerance)
        J, u = prob.J, prob.u.reshape(-1)
        ref = np.linalg.solve(np.eye(J.shape[1]) + w * J.T @ J, u + w * J.T @ prob.task)
        tol = 1e-7 if a.exact_cones else 1e-4
        assert np.abs(answer.z[: prog.nx] - ref).max() <= tol * max(1.0, np.abs(ref).max())


@pytest.mark.parametrize("name", INSTALLED)
def test_unattainable_task_is_reported_not_answered(infeasible_family: Family,
                                                     name: str) -> None:
    for _sc, prob in infeasible_family[:6]:
        a = adapter(name, prob.n)
        prog = stage2_program(prob, EMPTY, a.opts)
        with pytest.raises(SolveFailure):
            answer = a.solve(prog, None)
            # an adapter that returns something must fail our own checks
            check(prog, answer, a.opts.check_tolerance)


@pytest.mark.parametrize("name", INSTALLED)
def test_capabilities_are_declared(name: str) -> None:
    cls = SOLVERS[name]
    assert cls.name == name and cls.installed()
    for attr in ("exact_cones", "time_limit", "settable_tolerance", "warm_start",
                 "in_place_update", "inside_balls", "residual_cone"):
        assert isinstance(getattr(cls, attr), bool), attr
    if cls.inside_balls:
        assert cls.exact_cones
