"""solver="dual-newton": the exact speed-cone projection by Newton on the m-dim dual,
against Dykstra's alternating projection (an independent exact method), Clarabel and eq. 9."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import bind_cones, make_doc
from test_qp import FREE, binding_problems, infeasible_problems

import capswarm_qp as cq
from capswarm_qp.backends.dual_newton import solve_dual_newton
from capswarm_qp.backends.pinv import clip_speeds, solve_pinv
from capswarm_qp.linalg import RowSpace
from capswarm_qp.step import StepBuilder


def dykstra(J: np.ndarray, t: np.ndarray, v: np.ndarray, r: np.ndarray,
            iters: int = 200000) -> np.ndarray:
    """Euclidean projection of v onto {J x = t} intersected with the balls (Dykstra)."""
    rs = RowSpace(J)
    x, p, q = v.copy(), np.zeros_like(v), np.zeros_like(v)
    for k in range(iters):
        y = clip_speeds((x + p).reshape(-1, 3), r)[0].reshape(-1)
        p = x + p - y
        xn = y + q - rs.pinv(J @ (y + q) - t)
        q = y + q - xn
        if k > 10 and np.abs(xn - x).max() < 1e-15:
            return xn
        x = xn
    return x


def newton(sc: cq.Scenario, **opts: object) -> cq.Controller:
    return cq.Controller(sc, backend="qp", solver="dual-newton", closed_form_shortcut=False,
                         distance_constraints=False, **opts)


def paper_command(prob: cq.StepProblem) -> np.ndarray:
    rs = RowSpace(prob.J)
    return rs.pinv(prob.task) + rs.project(prob.u.reshape(-1))


def large_binding(count: int, seed: int = 21):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        n = [100, 150, 200][k % 3]
        sc = cq.random_scenario(n, int(rng.integers(3, 12)), 0, seed=seed + k)
        prob = StepBuilder(sc).build(sc.initial_positions, 0.0)
        bind_cones(prob, rng, 3.0)
        out.append((sc, prob))
    return out


BINDING = binding_problems(280, seed=5) + large_binding(12)


def test_nothing_active_one_step_is_eq9() -> None:
    worst, worst_one = 0.0, 0.0
    for sc, prob in FREE:
        ref = solve_pinv(prob, sc.controller).qdot
        sol = newton(sc).solve(prob)
        assert sol.solver == "dual-newton" and sol.iterations <= 2  # 2nd: round-off only
        worst = max(worst, float(np.abs(sol.qdot - ref).max()))
        one = solve_dual_newton(prob.J, prob.task, prob.u, prob.max_speed, max_iter=1)
        assert one.iterations == 1
        worst_one = max(worst_one, float(np.abs(one.x - ref).max()))
    assert worst <= 1e-10 and worst_one <= 1e-10


def test_binding_cones_equal_the_exact_projection() -> None:
    worst_dyk, worst_cl, newton_steps = 0.0, 0.0, []
    for sc, prob in BINDING:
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
            cl = cq.Controller(sc, backend="qp", closed_form_shortcut=False, tolerance=1e-11,
                               distance_constraints=False).solve(prob)
            worst_cl = max(worst_cl, float(np.abs(cl.qdot - sol.qdot).max()) / scale)
            u = prob.u
            # never a worse objective than the interior-point answer
            # (relative 1e-10: Clarabel's answer meets J x = task only to its tolerance)
            assert np.sum((sol.qdot - u) ** 2) <= np.sum((cl.qdot - u) ** 2) * (1 + 1e-10)
    assert worst_dyk <= 1e-8
    assert worst_cl <= 1e-5
    assert max(newton_steps) <= 30


def test_infeasible_task_handed_to_clarabel() -> None:
    for sc, prob in infeasible_problems(30):
        sol = newton(sc).solve(prob)
        ref = cq.Controller(sc, backend="qp", closed_form_shortcut=False,
                            distance_constraints=False).solve(prob)
        assert sol.stage == "stage1+2" and sol.solver == "clarabel"
        assert any("unattainable" in e for e in sol.events)
        np.testing.assert_allclose(sol.qdot, ref.qdot, atol=1e-12)


def test_weighted_dual() -> None:
    w = 1e4
    for sc, prob in FREE[:40]:
        J, t, u = prob.J, prob.task, prob.u.reshape(-1)
        ref = np.linalg.solve(np.eye(J.shape[1]) + w * J.T @ J, u + w * J.T @ t)
        sol = newton(sc, formulation="weighted", weight=w).solve(prob)
        assert sol.solver == "dual-newton" and sol.stage == "weighted"
        np.testing.assert_allclose(sol.qdot.reshape(-1), ref, atol=1e-9)
    for sc, prob in BINDING[:40]:
        sol = newton(sc, formulation="weighted", weight=w).solve(prob)
        cl = cq.Controller(sc, backend="qp", formulation="weighted", weight=w, tolerance=1e-11,
                           closed_form_shortcut=False, distance_constraints=False).solve(prob)
        assert np.all(np.linalg.norm(sol.qdot, axis=1) <= prob.max_speed * (1 + 1e-12))

        def f(x: np.ndarray, prob: cq.StepProblem = prob) -> float:
            return float(np.sum((x - prob.u) ** 2)
                         + w * np.sum((prob.J @ x.reshape(-1) - prob.task) ** 2))

        assert f(sol.qdot) <= f(cl.qdot) * (1 + 1e-10)


def test_warm_start_saves_steps() -> None:
    sc, prob = BINDING[0]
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
    from test_qp import dense_start

    sc = dense_start()
    res = cq.simulate(sc, backend="qp", duration=3.0)
    opts = {"formulation": formulation, "closed_form_shortcut": False, "weight": 1e4}
    dn = cq.Controller(sc, backend="qp", solver="dual-newton", **opts)
    cl = cq.Controller(sc, backend="qp", solver="clarabel", tolerance=1e-11, **opts)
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


def test_listed_and_runs_an_example() -> None:
    assert "dual-newton" in cq.available_solvers()
    sc = cq.load_scenario(__import__("conftest").SCENARIOS / "example_3b.toml")
    res = cq.simulate(sc, backend="qp", solver="dual-newton", duration=3.0)
    assert np.all(np.linalg.norm(res.velocities, axis=2) <= sc.max_speed * (1 + 1e-12))
    assert res.diagnostics["fallbacks"].sum() == 0


def test_dual_newton_cannot_be_a_fallback() -> None:
    sc, _ = FREE[0]
    with pytest.raises(cq.OptionError, match="first solver"):
        cq.Controller(sc, backend="qp", solver="clarabel", fallback=("dual-newton",))
