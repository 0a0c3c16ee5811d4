"""dual-newton is the default solver of backend="qp", Clarabel behind it (issue 16,
item 20): the chain, the answers against an independent reference, the steps it hands on,
and the options the default chain honours."""

from __future__ import annotations

from typing import Any

import numpy as np

import capswarm_qp as cq
from capswarm_qp import testing
from capswarm_qp.step import StepBuilder


def test_the_default_chain_is_dual_newton_then_clarabel(example: Any) -> None:
    sc = example("example_3b")
    ctrl = cq.Controller(sc, "qp")
    assert [a.name for a in ctrl.solver.chain] == ["dual-newton", "clarabel"]
    assert cq.QPOptions().solver == "dual-newton" and cq.QPOptions().fallback == ("clarabel",)
    assert [a.name for a in cq.Controller(sc, "qp", solver="clarabel").solver.chain] == [
        "clarabel"]


def test_the_default_answers_binding_steps_exactly(binding_family: testing.Family) -> None:
    worst, solvers = 0.0, set()
    for sc, prob in binding_family[:16]:
        sol = cq.Controller(sc, "qp", closed_form_shortcut=False).solve(prob)
        solvers.add(sol.solver)
        ref = testing.dykstra(prob.J, prob.task, prob.u.reshape(-1), prob.max_speed)
        worst = max(worst, float(np.abs(sol.qdot.reshape(-1) - ref).max()))
        assert np.all(np.linalg.norm(sol.qdot, axis=1) <= prob.max_speed * (1 + 1e-12))
    assert solvers == {"dual-newton"} and worst <= 1e-8


def test_steps_outside_dual_newton_go_to_clarabel(infeasible_family: testing.Family) -> None:
    for sc, prob in infeasible_family[:5]:  # unattainable task: stage 1 is Clarabel's
        sol = cq.Controller(sc, "qp", closed_form_shortcut=False).solve(prob)
        assert sol.solver == "clarabel" and sol.stage == cq.Stage.STAGE1_2
        assert any("dual-newton" in e for e in sol.events) and sol.fallbacks == 0
    # a pair already inside d_safe needs slacks: Clarabel
    P = np.array([[0.0, 0.0, 1.0], [0.22, 0.0, 1.0], [3.0, 3.0, 1.0]])
    sc = cq.scenario_from_dict(testing.make_doc(P, np.array([[1.5, 1.5, 1.0]]), 0.8,
                                                safety={"d_safe": 0.05}))
    prob = StepBuilder(sc, distance_rows=True).build(P, 0.0)
    assert np.any(prob.rows.bound > 0)
    sol = cq.Controller(sc, "qp", closed_form_shortcut=False).solve(prob)
    assert sol.solver == "clarabel"
    assert any("rows the limits cannot meet for sure need slacks" in e for e in sol.events)


def test_the_default_chain_honours_time_limit_and_tolerance(example: Any) -> None:
    sc = example("example_3b")
    res = cq.simulate(sc, "qp", time_limit=0.5, tolerance=1e-8, duration=0.5)
    assert np.all(np.isfinite(res.velocities))
    ctrl = cq.Controller(sc, "qp", time_limit=1e-9, fallback=(), closed_form_shortcut=False)
    sol = ctrl.step_full(sc.initial_positions, 0.0)
    assert any("time limit" in e for e in sol.events)
