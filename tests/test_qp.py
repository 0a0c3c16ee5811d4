"""The qp backend: equivalence with eq. 9, exact cross-check of the speed correction,
distance constraints from FCL geometry, fallbacks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cases import law_excess

import capswarm_qp as cq
from capswarm_qp.backends.pinv import solve_pinv
from capswarm_qp.backends.qp.residuals import QPSolution
from capswarm_qp.backends.qp.solvers.clarabel_ import ClarabelAdapter
from capswarm_qp.backends.qp.solvers.osqp_ import OsqpAdapter
from capswarm_qp.backends.row_space import RowSpace
from capswarm_qp.geometry.distance import DistanceModel, DistanceRows
from capswarm_qp.geometry.neighbours import min_pair_distance
from capswarm_qp.step import StepBuilder
from capswarm_qp.testing import (
    Family,
    binding_problems,
    dense_start,
    dykstra,
    infeasible_problems,
    make_doc,
)

QP_SOLVERS = ["osqp"] + [s for s in cq.available_solvers() if s.startswith("qpsolvers:")]


def qp_solve(sc: cq.Scenario, prob: cq.StepProblem, **opts: object) -> cq.StepSolution:
    ctrl = cq.Controller(sc, backend="qp", closed_form_shortcut=False, **opts)
    return ctrl.solve(prob)


@pytest.mark.parametrize("solver", ["clarabel", "cvxpy"])
def test_strict_equals_pinv_when_nothing_active_exact(free_family: Family, solver: str) -> None:
    worst = 0.0
    for sc, prob in free_family:
        ref = solve_pinv(prob, sc.controller)
        assert ref.iterations == 0
        sol = qp_solve(sc, prob, solver=solver)
        assert sol.solver == solver and sol.fallbacks == 0 and sol.stage == "stage2"
        worst = max(worst, float(np.abs(sol.qdot - ref.qdot).max()))
    assert worst <= 1e-7


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_strict_equals_pinv_when_nothing_active_qpsolvers(free_family: Family,
                                                          solver: str) -> None:
    worst = 0.0
    for sc, prob in free_family:
        ref = solve_pinv(prob, sc.controller)
        sol = qp_solve(sc, prob, solver=solver)
        assert sol.solver == solver and sol.fallbacks == 0, sol.events
        worst = max(worst, float(np.abs(sol.qdot - ref.qdot).max()))
    assert worst <= 1e-5


def test_shortcut_returns_the_closed_form_without_a_solver(free_family: Family) -> None:
    sc, prob = free_family[0]
    sol = cq.Controller(sc, backend="qp").solve(prob)
    assert sol.stage == "closed_form"
    np.testing.assert_array_equal(sol.qdot, solve_pinv(prob, sc.controller).qdot)


def test_weighted_equals_its_closed_form(free_family: Family) -> None:
    worst = 0.0
    for sc, prob in free_family[:60]:
        w = 1e4
        J, task, u = prob.J, prob.task, prob.u.reshape(-1)
        ref = np.linalg.solve(np.eye(J.shape[1]) + w * J.T @ J, u + w * J.T @ task)
        for solver in ("dual-newton", "clarabel"):  # the default and the solver behind it
            sol = qp_solve(sc, prob, formulation="weighted", weight=w, solver=solver)
            assert sol.stage == "weighted" and sol.solver == solver
            worst = max(worst, float(np.abs(sol.qdot.reshape(-1) - ref).max()))
    assert worst <= 1e-7


def test_cross_check_with_binding_cones() -> None:
    gaps = []
    for sc, prob in binding_problems(60):
        settings = sc.controller.__class__(**{**sc.controller.__dict__,
                                              "max_iterations": 20000,
                                              "speed_tolerance": 1e-12,
                                              "speed_correction": "alternating"})
        it = solve_pinv(prob, settings)
        nearest = solve_pinv(prob, settings.__class__(**{**settings.__dict__,
                                                         "speed_correction": "nearest"}))
        qd = solve_pinv(prob, settings.__class__(**{**settings.__dict__,
                                                    "max_iterations": 0})).qdot
        # the unclipped paper command: eq. 9 before any correction
        rs = RowSpace(prob.J)
        qd = (rs.pinv(prob.task) + rs.project(prob.u.reshape(-1))).reshape(-1, 3)
        ex = cq.Controller(sc, backend="qp", solver="clarabel").solve(prob)
        assert ex.stage == "stage2"
        speed = np.linalg.norm(ex.qdot, axis=1)
        assert np.all(speed <= prob.max_speed * (1 + 1e-8))
        assert law_excess(ex) <= 1e-7 * prob.max_speed.max()  # Clarabel's own tolerance
        if it.converged:
            assert ex.task_residual <= 1e-7 * max(1.0, float(np.abs(prob.task).max()))
        d_it = float(np.linalg.norm(it.qdot - qd))
        d_ex = float(np.linalg.norm(ex.qdot - qd))
        assert d_ex <= d_it * (1 + 1e-7) + 1e-9
        gaps.append((d_it**2 - d_ex**2) / max(d_ex**2, 1e-300))
        # the smooth law's nearest-command correction is the exact projection (Dykstra's;
        # Clarabel's answer at the backend's tolerances is up to ~6e-5 m/s off it)
        exact = dykstra(prob.J, prob.task, qd.reshape(-1), prob.max_speed).reshape(-1, 3)
        np.testing.assert_allclose(nearest.qdot, exact, rtol=0, atol=1e-9)
        assert float(np.linalg.norm(nearest.qdot - qd)) <= d_ex * (1 + 1e-7)  # its 1e-8 excess
    assert max(gaps) > 1e-3  # the paper's loop is measurably suboptimal somewhere


def _example_3b_states(scenarios_dir: Path, step_every: int = 100):
    sc = cq.load_scenario(scenarios_dir / "example_3b.toml")
    res = cq.simulate(sc, duration=30.0)
    builder = StepBuilder(sc)
    return sc, [builder.build(res.positions[k], res.t[k])
                for k in range(0, res.n_steps, step_every)]


def test_example_3b_exact_against_iterative(scenarios_dir: Path) -> None:
    sc, problems = _example_3b_states(scenarios_dir)
    ctrl = cq.Controller(sc, backend="qp", distance_constraints=False)
    infeasible = 0
    for prob in problems:
        it = solve_pinv(prob, sc.controller)
        ex = ctrl.solve(prob)
        assert np.all(np.linalg.norm(ex.qdot, axis=1) <= prob.max_speed * (1 + 1e-8))
        assert law_excess(ex) <= 1e-7 * prob.max_speed.max()
        tol = 1e-7 * max(1.0, float(np.abs(prob.task).max()))
        if it.converged and it.task_residual <= tol:
            assert ex.task_residual <= tol
        if ex.stage == "stage1+2":
            infeasible += 1
            # the task cannot be met: the exact answer is never worse than the heuristic
            assert ex.task_residual <= it.task_residual * (1 + 1e-8) + 1e-12
    assert infeasible >= 1  # Example 3b's first seconds


def test_infeasible_task_least_squares() -> None:
    for sc, prob in infeasible_problems(30):
        it = solve_pinv(prob, sc.controller)
        ex = cq.Controller(sc, backend="qp", distance_constraints=False).solve(prob)
        assert ex.stage == "stage1+2"
        assert ex.task_residual <= it.task_residual * (1 + 1e-8) + 1e-12
        assert np.all(np.linalg.norm(ex.qdot, axis=1) <= 0.01 * (1 + 1e-12))


def test_fcl_rows_match_closed_form(rng: np.random.Generator) -> None:
    doc = make_doc(np.array([[9.0, 9.0, 1.0]]), np.array([[20.0, 20.0, 0.0]]), 0.5,
                   obstacles=[{"type": "cylinder", "center": [0.0, 0.0], "radius": 0.7},
                              {"type": "cylinder", "center": [2.5, 0.3], "radius": 0.4}])
    sc = cq.scenario_from_dict(doc)
    model = DistanceModel(sc.radius, sc.max_speed, sc.obstacles, sc.safety)
    P = np.column_stack([rng.uniform(-2, 4, 400), rng.uniform(-2, 2, 400),
                         rng.uniform(-3, 3, 400)])
    r = sc.radius[0]
    model.radius = np.full(len(P), r)
    rows = model._obstacle_rows(P)
    assert rows is not None
    ii, _, _, cc, normal, gap = rows
    cylinders = sc.obstacles.groups[0]
    centers, radii = cylinders.centers[cc], cylinders.radii[cc]
    rel = P[ii, :2] - centers
    dist = np.hypot(rel[:, 0], rel[:, 1])
    np.testing.assert_allclose(gap, dist - radii - r, atol=1e-9)
    np.testing.assert_allclose(normal[:, :2], rel / dist[:, None], atol=1e-8)
    assert np.all(np.abs(normal[:, 2]) < 1e-8)
    assert np.any(gap < 0)  # penetrating cases are covered by the closed form
    assert np.all(np.abs(P[ii, 2]) < 3.0)  # FCL stand-ins end at 5 km: compared below it


def test_rows_and_bounded_slack() -> None:
    # two units closer than d_safe and too slow to restore it in one step (the row asks
    # for 5 (0.05 - 0.02) = 0.15 m/s of separation, the cones allow 0.1): the row is
    # relaxed, but never below 0 (nobody is commanded deeper into the violation)
    P = np.array([[0.0, 0.0, 1.0], [0.22, 0.0, 1.0], [3.0, 3.0, 3.0]])
    O = np.array([[1.0, 3.0, 0.0]])
    sc = cq.scenario_from_dict(make_doc(P, O, 1.5, defaults={"max_speed": 0.05}))
    ctrl = cq.Controller(sc, backend="qp")
    ctrl.reference = None  # no rate ball: the law's own command
    prob = ctrl.build(P, 0.0)
    rows = prob.rows
    assert isinstance(rows, DistanceRows) and rows.count >= 1
    k = int(np.flatnonzero(rows.kind == 0)[0])
    assert rows.gap[k] == pytest.approx(0.02) and rows.bound[k] > 0
    prob.u[0] = [1e3, 0, 0]  # push unit 0 into unit 1
    prob.u[1] = [-1e3, 0, 0]
    sol = ctrl.solve(prob)
    assert sol.relaxed == 1
    assert sol.max_relaxation == pytest.approx(0.05, rel=1e-5)  # 0.15 asked, 0.1 possible
    assert rows.values(sol.qdot)[k] >= -1e-9  # separation not decreasing


def surface_gaps(sc: cq.Scenario, res: cq.Result) -> tuple[float, float]:
    r = float(sc.radius.max())
    assert np.all(sc.radius == r)
    unit = min(min_pair_distance(p) for p in res.positions) - 2 * r
    obs = float(res.obstacle_clearance(sc.obstacles).min()) - r
    return unit, obs


def test_dense_start_no_distance_violation() -> None:
    sc = dense_start()
    assert sc.n_units >= 20
    res = cq.simulate(sc, backend="qp")
    unit, obs = surface_gaps(sc, res)
    assert unit >= sc.safety.d_safe - 1e-9 and obs >= sc.safety.d_safe - 1e-9
    assert res.diagnostics["rows"].max() > 0
    # the same start with the paper's fields only does go below d_safe: the rows matter
    unit_pinv, _ = surface_gaps(sc, cq.simulate(sc, backend="pinv", law="paper"))
    assert unit_pinv < sc.safety.d_safe
    assert np.all(np.linalg.norm(res.velocities, axis=2) <= sc.max_speed * (1 + 1e-9))
    assert law_excess(res) <= 1e-7 * sc.max_speed.max()


@pytest.mark.parametrize("fault", ["raise", "none", "nan"])
def test_fault_injection_falls_back(scenarios_dir: Path, monkeypatch: pytest.MonkeyPatch,
                                    fault: str) -> None:
    def broken(self, prog, x0):  # noqa: ANN001
        if fault == "raise":
            raise RuntimeError("injected")
        if fault == "none":
            return QPSolution(None, "osqp")  # type: ignore[arg-type]
        return QPSolution(np.full(prog.nz, np.nan), "osqp")

    sc = cq.load_scenario(scenarios_dir / "example_3b.toml")
    monkeypatch.setattr(OsqpAdapter, "solve", broken)
    res = cq.simulate(sc, backend="qp", solver="osqp", duration=0.5)
    d = res.diagnostics
    assert np.all(d["fallbacks"][d["stage"] >= 2] >= 1)  # every solve fell back to clarabel
    assert np.all(np.isfinite(res.velocities))
    # and with every solver broken: the pinv law, recorded, and the run completes
    monkeypatch.setattr(ClarabelAdapter, "solve", broken)
    res = cq.simulate(sc, backend="qp", solver="osqp", duration=0.5)
    stages = res.diagnostics["stage"]
    assert np.any(stages == 5) and np.all(np.isfinite(res.velocities))
    assert np.all(np.linalg.norm(res.velocities, axis=2) <= sc.max_speed * (1 + 1e-12))


@pytest.mark.parametrize(("opts", "match"), [
    ({"solver": "nope"}, "is unknown"),
    ({"formulation": "lexi"}, "unknown value 'lexi'"),
    ({"facets": 3}, "facets"),
    ({"weight": -1.0}, ">= 0|> 0"),
])
def test_bad_qp_options(free_family: Family, opts: dict[str, object], match: str) -> None:
    sc, _ = free_family[0]
    with pytest.raises(cq.OptionError, match=match):
        cq.Controller(sc, backend="qp", **opts)


def test_qp_option_rejected_on_pinv(free_family: Family) -> None:
    sc, _ = free_family[0]
    with pytest.raises(cq.OptionError, match="unknown option 'solver'"):
        cq.Controller(sc, backend="pinv", solver="clarabel")


def test_pruned_rows_do_not_change_the_answer() -> None:
    sc = dense_start()
    res = cq.simulate(sc, backend="qp", duration=1.0)
    full = cq.Controller(sc, backend="qp", closed_form_shortcut=False)
    full.builder.limit("distance").model.prune = False
    pruned = cq.Controller(sc, backend="qp", closed_form_shortcut=False)
    full.reference = pruned.reference = None  # no rate ball: the law's own command
    fewer = 0
    for k in range(0, res.n_steps, 10):
        pa = full.build(res.positions[k], res.t[k])
        a = full.solve(pa)
        b = pruned.solve(pruned.build(res.positions[k], res.t[k]))
        fewer += int(b.rows < a.rows)
        # the same optimum: equal objectives, and the pruned answer meets every full row
        fa, fb = (float(np.sum((s.qdot - pa.u) ** 2)) for s in (a, b))
        assert abs(fa - fb) <= 1e-9 * max(fa, 1.0)
        assert pa.rows.violation(b.qdot).max(initial=0.0) <= 1e-7
        # (qdot itself agrees only to Clarabel's accuracy, ~sqrt(tol |f|) with |u| ~ 1e3)
    assert fewer > 0
