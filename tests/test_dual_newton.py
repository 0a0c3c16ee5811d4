"""solver="dual-newton": the exact speed-cone projection by Newton on the m-dim dual,
against Dykstra's alternating projection (an independent exact method), Clarabel and eq. 9."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.backends.pinv import solve_pinv
from capswarm_qp.backends.qp.dual_newton import solve_dual_newton
from capswarm_qp.backends.qp.solvers.osqp_ import OsqpAdapter
from capswarm_qp.errors import SolveFailure
from capswarm_qp.testing import (
    Family,
    dense_start,
    dykstra,
    make_doc,
    paper_command,
    parallel_rows,
)


def newton(sc: cq.Scenario, **opts: object) -> cq.Controller:
    return cq.Controller(sc, backend="qp", solver="dual-newton", closed_form_shortcut=False,
                         distance_constraints=False, **opts)


def test_nothing_active_one_step_is_eq9(free_family: Family) -> None:
    worst, worst_one = 0.0, 0.0
    for sc, prob in free_family:
        ref = solve_pinv(prob, sc.controller).qdot
        sol = newton(sc).solve(prob)
        assert sol.solver == "dual-newton" and sol.iterations <= 2  # 2nd: round-off only
        worst = max(worst, float(np.abs(sol.qdot - ref).max()))
        one = solve_dual_newton(prob.J, prob.task, prob.u, prob.max_speed, max_iter=1)
        assert one.iterations == 1
        worst_one = max(worst_one, float(np.abs(one.x - ref).max()))
    assert worst <= 1e-10 and worst_one <= 1e-10


def test_binding_cones_equal_the_exact_projection(binding_family: Family) -> None:
    worst_dyk, worst_cl, newton_steps = 0.0, 0.0, []
    for sc, prob in binding_family:
        sol = newton(sc).solve(prob)
        assert sol.solver == "dual-newton" and sol.stage == "stage2"
        speed = np.linalg.norm(sol.qdot, axis=1)
        assert np.all(speed <= prob.max_speed * (1 + 1e-12))  # cone excess <= 1e-12
        assert np.any(speed >= prob.max_speed * (1 - 1e-9))  # the cones do bind
        assert sol.task_residual <= 1e-10 * max(1.0, float(np.abs(prob.task).max()))
        scale = max(1.0, float(np.abs(sol.qdot).max()))
        ref = dykstra(prob.J, prob.task, paper_command(prob), prob.max_speed)
        worst_dyk = max(worst_dyk, float(np.abs(sol.qdot.reshape(-1) - ref).max()) / scale)
        newton_steps.append(sol.iterations)
        if prob.n <= 12:  # Clarabel at 1e-11: its own qdot accuracy is ~1e-6
            cl = cq.Controller(sc, backend="qp", solver="clarabel", closed_form_shortcut=False,
                               tolerance=1e-11, distance_constraints=False).solve(prob)
            assert cl.solver == "clarabel"  # the reference is the interior-point method
            worst_cl = max(worst_cl, float(np.abs(cl.qdot - sol.qdot).max()) / scale)
            u = prob.u
            # never a worse objective than the interior-point answer
            # (relative 1e-10: Clarabel's answer meets J x = task only to its tolerance)
            assert np.sum((sol.qdot - u) ** 2) <= np.sum((cl.qdot - u) ** 2) * (1 + 1e-10)
    assert worst_dyk <= 1e-8
    assert worst_cl <= 1e-5
    assert max(newton_steps) <= 30


def test_infeasible_task_handed_to_clarabel(infeasible_family: Family) -> None:
    for sc, prob in infeasible_family:
        sol = newton(sc).solve(prob)
        # the reference: Clarabel named, at a tight tolerance, not the default chain
        ref = cq.Controller(sc, backend="qp", solver="clarabel", tolerance=1e-11,
                            closed_form_shortcut=False, distance_constraints=False
                            ).solve(prob)
        assert ref.solver == "clarabel" and ref.stage == "stage1+2"
        assert sol.stage == "stage1+2" and sol.solver == "clarabel"
        assert any("unattainable" in e for e in sol.events)
        scale = max(1.0, float(np.abs(ref.qdot).max()))
        assert np.abs(sol.qdot - ref.qdot).max() <= 1e-5 * scale


@pytest.mark.parametrize("consistent", [True, False])
def test_singular_rows_stop_at_once(consistent: bool) -> None:
    """Parallel rows with no unit clipped (no ridge): the Newton direction of a singular
    H is not an ascent one. Before the ascent guard (compiled.py ``_direction``) the
    contradicting rows took 60 Newton steps of 31-evaluation line searches on a slope of
    ~1e-34 and ended neither converged nor flagged (the qp cylinder test, 128-133 s per
    case); now the unattainable-task test fires within a few steps. Rows that agree
    still converge."""
    from capswarm_qp.backends.balls import VelocitySets
    from capswarm_qp.backends.qp.dual_newton.batch import solve_dual_newton_batch
    J, task, u, r = parallel_rows(np.random.default_rng(11), 40, 2, consistent)
    res = solve_dual_newton_batch(J, task, u, VelocitySets(r))
    if consistent:
        assert res.converged.all() and not res.infeasible.any()
        assert res.residual.max() <= 1e-10 and res.iterations.max() <= 3
    else:
        assert res.infeasible.all() and not res.converged.any()
        assert res.iterations.max() <= 10
    # no long line searches: the full step (or one trial more) per Newton step
    assert np.all(res.evaluations <= 2 * res.iterations + 1)


def test_weighted_dual(free_family: Family, binding_family: Family) -> None:
    w = 1e4
    for sc, prob in free_family[:40]:
        J, t, u = prob.J, prob.task, prob.u.reshape(-1)
        ref = np.linalg.solve(np.eye(J.shape[1]) + w * J.T @ J, u + w * J.T @ t)
        sol = newton(sc, formulation="weighted", weight=w).solve(prob)
        assert sol.solver == "dual-newton" and sol.stage == "weighted"
        np.testing.assert_allclose(sol.qdot.reshape(-1), ref, atol=1e-9)
    for sc, prob in binding_family[:40]:
        sol = newton(sc, formulation="weighted", weight=w).solve(prob)
        cl = cq.Controller(sc, backend="qp", formulation="weighted", weight=w, tolerance=1e-11,
                           solver="clarabel", closed_form_shortcut=False,
                           distance_constraints=False).solve(prob)
        assert cl.solver == "clarabel"  # the reference is the interior-point method
        assert np.all(np.linalg.norm(sol.qdot, axis=1) <= prob.max_speed * (1 + 1e-12))

        def f(x: np.ndarray, prob: cq.StepProblem = prob) -> float:
            return float(np.sum((x - prob.u) ** 2)
                         + w * np.sum((prob.J @ x.reshape(-1) - prob.task) ** 2))

        assert f(sol.qdot) <= f(cl.qdot) * (1 + 1e-10)


def test_warm_start_saves_steps(binding_family: Family) -> None:
    sc, prob = binding_family[0]
    cold = solve_dual_newton(prob.J, prob.task, prob.u, prob.max_speed)
    warm = solve_dual_newton(prob.J, prob.task * (1 + 1e-3), prob.u, prob.max_speed,
                             lam0=cold.lam)
    assert cold.converged and warm.converged and warm.iterations < cold.iterations


def test_rows_inside_d_safe_go_to_the_clarabel_path() -> None:
    # gap 0.02 m < d_safe: the row needs a slack, which the dual does not model
    P = np.array([[0.0, 0.0, 1.0], [0.22, 0.0, 1.0], [3.0, 3.0, 3.0]])
    O = np.array([[1.0, 3.0, 0.0]])
    sc = cq.scenario_from_dict(make_doc(P, O, 1.5, defaults={"max_speed": 0.05}))
    ctrl = cq.Controller(sc, backend="qp", solver="dual-newton", closed_form_shortcut=False)
    sol = ctrl.solve(ctrl.build(P, 0.0))
    assert sol.solver == "clarabel" and any("need slacks" in e for e in sol.events)


@pytest.mark.parametrize("formulation", ["strict", "weighted"])
def test_distance_rows_by_active_set(formulation: str) -> None:
    sc = dense_start()
    # the states of a paper-law run: its uncapped fields press the packed units together,
    # so that rows bind at 13 of the 30 sampled steps (1 of 30 along a smooth-law run)
    res = cq.simulate(sc, backend="qp", duration=3.0, law="paper")
    opts = {"formulation": formulation, "closed_form_shortcut": False, "weight": 1e4}
    # the paper's fields too, which press the units into the rows at these states
    dn = cq.Controller(sc, backend="qp", solver="dual-newton", law="paper", **opts)
    dn.reference = None  # the rows alone: no rate ball around a previous command
    cl = cq.Controller(sc, backend="qp", solver="clarabel", tolerance=1e-11, law="paper",
                       **opts)
    solved, active = 0, 0
    for k in range(0, res.n_steps, 10):
        p = dn.build(res.positions[k], res.t[k])
        a, b = dn.solve(p), cl.solve(p)
        assert p.rows is not None and p.rows.count > 0
        if a.solver != "dual-newton":
            continue
        solved += 1
        active += int(any("rows active" in e and not e.startswith("dual-newton: 0 ") for e in
                          a.events))
        assert p.rows.violation(a.qdot).max(initial=0.0) <= 1e-9
        assert np.all(np.linalg.norm(a.qdot, axis=1) <= p.max_speed * (1 + 1e-12))

        def f(x: np.ndarray, p: cq.StepProblem = p) -> float:
            e = p.J @ x.reshape(-1) - p.task
            return float(np.sum((x - p.u) ** 2) + (1e4 * e @ e if formulation == "weighted"
                                                   else 0.0))

        # the same optimum as the interior-point method, never worse beyond its accuracy
        assert f(a.qdot) <= f(b.qdot) * (1 + 1e-10) + 1e-12
        if formulation == "strict":
            assert a.task_residual <= 1e-9
    assert solved >= 25 and active >= 1


def test_listed_and_runs_an_example(scenarios_dir: Path) -> None:
    assert "dual-newton" in cq.available_solvers()
    sc = cq.load_scenario(scenarios_dir / "example_3b.toml")
    res = cq.simulate(sc, backend="qp", solver="dual-newton", duration=3.0)
    assert np.all(np.linalg.norm(res.velocities, axis=2) <= sc.max_speed * (1 + 1e-12))
    assert res.diagnostics["fallbacks"].sum() == 0


def test_dual_newton_in_the_fallback_chain(monkeypatch: pytest.MonkeyPatch,
                                           binding_family: Family) -> None:
    # dual-newton is a strategy like any other: behind a failing first solver it answers
    def broken(self: object, prog: object, x0: object) -> None:
        raise SolveFailure("injected")

    monkeypatch.setattr(OsqpAdapter, "solve", broken)
    sc, prob = binding_family[0]
    sol = cq.Controller(sc, backend="qp", solver="osqp", fallback=("dual-newton",),
                        closed_form_shortcut=False, distance_constraints=False).solve(prob)
    assert sol.solver == "dual-newton" and sol.fallbacks == 1 and sol.stage == "stage2"
    assert "osqp: injected" in sol.events
