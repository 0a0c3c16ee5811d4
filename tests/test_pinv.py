"""The pinv backend (eq. 9, speed correction, rank loss, promotion) against dense references."""

from __future__ import annotations

import numpy as np
import pytest
from cases import law_excess

import capswarm_qp as cq
from capswarm_qp.backends.pinv import solve_pinv
from capswarm_qp.step import build_step
from capswarm_qp.testing import bind_cones, dense_reference, make_doc, random_positions


def random_problem(rng: np.random.Generator, n: int, m: int, vmax: float = 1e6,
                   **controller: object) -> tuple[cq.Scenario, cq.StepProblem]:
    P = random_positions(rng, n, scale=2.0, min_sep=0.35)
    O = random_positions(rng, m, scale=2.5, min_sep=0.5)
    desired = [float(x) for x in rng.uniform(0.2, 2.0, m)]
    doc = make_doc(P, O, desired, defaults={"max_speed": vmax, "radius": 0.05},
                   controller=dict(controller))
    try:
        sc = cq.scenario_from_dict(doc)
    except cq.ScenarioError:
        return random_problem(rng, n, m, vmax, **controller)
    return sc, build_step(sc, sc.initial_positions, 0.0)


def test_equals_dense_reference_when_no_limit_active(rng: np.random.Generator) -> None:
    checked = 0
    for _ in range(60):
        n, m = int(rng.integers(2, 9)), int(rng.integers(1, 5))
        sc, prob = random_problem(rng, n, m, promote=False)
        sol = solve_pinv(prob, sc.controller)
        assert sol.iterations == 0 and not sol.clipped  # no limit active
        ref = dense_reference(prob)
        scale = max(1.0, float(np.abs(ref).max()))
        assert np.abs(sol.qdot - ref).max() <= 1e-9 * scale
        checked += int(np.abs(prob.u).max() > 0)  # some draws exercise the null space
    assert checked > 5


def test_at_target_with_no_secondary_field_commands_zero() -> None:
    P = np.array([[1.0, 4.0, 1.0], [2.0, 5.0, 2.0], [3.0, 6.0, 3.0]])
    O = np.array([[1.0, 0.0, 0.0], [4.0, -2.0, 4.0]])
    base = cq.scenario_from_dict(make_doc(P, O))
    V, _ = cq.coverage(base, P)
    sc = cq.scenario_from_dict(make_doc(P, O, [float(v) for v in V]))
    qdot = cq.Controller(sc).step(P, 0.0)
    assert np.abs(qdot).max() <= 1e-12


def test_rank_loss_more_objectives_than_coordinates(rng: np.random.Generator) -> None:
    # n = 1, m = 4: J is 4 x 3, J J^T is singular; the truncated inverse must equal the
    # Moore-Penrose least-squares answer.
    P = np.array([[0.3, 0.2, 0.1]])
    O = np.array([[1.5, 0, 0], [0, 1.4, 0], [0, 0, 1.6], [-1.2, -1.1, 0.4]])
    with pytest.warns(cq.CapswarmWarning, match="more rows than columns"):
        sc = cq.scenario_from_dict(make_doc(P, O, [0.3, 0.5, 0.7, 0.2],
                                            defaults={"max_speed": 1e6}))
    prob = build_step(sc, P, 0.0)
    sol = solve_pinv(prob, sc.controller)
    assert sol.inverse == "truncated" and sol.rank == 3
    np.testing.assert_allclose(sol.qdot, dense_reference(prob), rtol=1e-8, atol=1e-10)


def test_rank_loss_two_objectives_at_the_same_point() -> None:
    P = np.array([[0.0, 0.0, 0.0], [2.0, 0.5, 0.0]])
    O = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    with pytest.warns(cq.CapswarmWarning, match="same point"):
        sc = cq.scenario_from_dict(make_doc(P, O, [0.5, 0.9], defaults={"max_speed": 1e6}))
    prob = build_step(sc, P, 0.0)
    sol = solve_pinv(prob, sc.controller)
    assert sol.inverse == "truncated" and sol.rank == 1
    assert np.all(np.isfinite(sol.qdot))
    np.testing.assert_allclose(sol.qdot, dense_reference(prob), rtol=1e-8, atol=1e-10)


def test_all_units_far_away_gives_finite_command() -> None:
    P = np.array([[400.0, 0.0, 0.0], [0.0, 500.0, 0.0]])
    O = np.array([[0.0, 0.0, 0.0]])
    sc = cq.scenario_from_dict(make_doc(P, O, 1.0))
    sol = cq.Controller(sc).step_full(P, 0.0)
    assert np.all(np.isfinite(sol.qdot))
    assert np.all(np.linalg.norm(sol.qdot, axis=1) <= sc.max_speed * (1 + 1e-12))
    assert law_excess(sol) <= 1e-6 * sc.max_speed.max()  # the law's limit, not the clip's


def test_speed_correction_keeps_limits_and_task(rng: np.random.Generator) -> None:
    binding = 0
    for _ in range(40):
        n, m = int(rng.integers(4, 10)), int(rng.integers(1, 4))
        sc, prob = random_problem(rng, n, m, promote=False, speed_tolerance=1e-12,
                                  max_iterations=20000)
        # A feasible set with an interior: x0 = J^+ task meets the task, and every limit
        # is above |x0_i|; a large secondary vector then pushes qdot^d over the limits.
        bind_cones(prob, rng, 10.0)
        sol = solve_pinv(prob, sc.controller)
        speed = np.linalg.norm(sol.qdot, axis=1)
        assert sol.iterations > 0
        assert np.all(speed <= prob.max_speed * (1 + 1e-12))
        # the correction itself meets the limits (the final clip only trims its 1e-12)
        assert law_excess(sol) <= 1e-12 * prob.max_speed.max() or not sol.converged
        if sol.converged:
            binding += 1
            # the correction moves only in the null space: the task velocity is kept
            assert sol.task_residual <= 1e-9 * max(1.0, float(np.abs(prob.task).max()))
    assert binding >= 20


def test_speed_correction_cap_then_radial_clip() -> None:
    P = np.array([[1.0, 4.0, 1.0], [2.0, 5.0, 2.0], [3.0, 6.0, 3.0], [4.0, 7.0, 4.0]])
    O = np.array([[1.0, 0.0, 0.0], [4.0, -2.0, 4.0]])
    sc = cq.scenario_from_dict(make_doc(P, O, [3.0, 3.0], defaults={"max_speed": 0.01}))
    ctrl = cq.Controller(sc, max_iterations=3, speed_correction="alternating")
    ctrl.reference = None  # no rate ball: the law's own command
    sol = ctrl.step_full(P, 0.0)
    assert sol.iterations == 3 and not sol.converged and sol.clipped
    assert np.all(np.linalg.norm(sol.qdot, axis=1) <= 0.01 * (1 + 1e-12))


def _promotion_scenario(**controller: object) -> tuple[cq.Scenario, np.ndarray]:
    # One unit, three objectives: 3n = m, so the null space is {0} and any avoidance
    # vector has a vanishing projection; the unit starts 0.15 m from the cylinder.
    P = np.array([[0.0, 0.0, 1.0]])
    O = np.array([[1.5, 0.0, 1.0], [0.0, 1.5, 1.0], [0.0, -0.5, 2.5]])
    doc = make_doc(P, O, [0.5, 0.5, 0.5], controller=dict(controller),
                   obstacles=[{"type": "cylinder", "center": [-0.65, 0.0], "radius": 0.5}],
                   shadows={"enabled": False})
    return cq.scenario_from_dict(doc), P


def test_avoidance_promoted_when_projection_vanishes() -> None:
    sc, P = _promotion_scenario()
    ctrl = cq.Controller(sc)
    ctrl.reference = None  # no rate ball: the law's own command
    sol = ctrl.step_full(P, 0.0)
    assert sol.promoted.tolist() == [0]
    assert sol.null_ratio < 1e-6
    # the unit moves straight away from the obstacle at its speed limit
    np.testing.assert_allclose(sol.qdot[0], [1.0, 0.0, 0.0], atol=1e-12)


def test_promotion_can_be_turned_off() -> None:
    sc, P = _promotion_scenario(promote=False)
    prob = build_step(sc, P, 0.0)
    sol = solve_pinv(prob, sc.controller)
    assert sol.promoted.size == 0
    # without promotion the avoidance is projected away: the command is the task part
    expected = np.linalg.pinv(prob.J) @ prob.task
    expected /= max(1.0, np.linalg.norm(expected))  # final radial clip to 1.0
    np.testing.assert_allclose(sol.qdot[0], expected, atol=1e-9)


def test_not_promoted_when_null_space_keeps_the_avoidance() -> None:
    P = np.array([[0.0, 0.0, 1.0], [3.0, 3.0, 1.0], [-3.0, 3.0, 2.0]])
    O = np.array([[1.5, 0.0, 1.0]])
    doc = make_doc(P, O, 0.5,
                   obstacles=[{"type": "cylinder", "center": [-0.65, 0.0], "radius": 0.5}],
                   shadows={"enabled": False})
    sc = cq.scenario_from_dict(doc)
    sol = cq.Controller(sc).step_full(P, 0.0)
    assert sol.promoted.size == 0 and sol.null_ratio > 0.5


@pytest.mark.parametrize("bad", [{"promote": 1}, {"max_iterations": 2.5},
                                 {"nonsense": 1.0}, {"K": float("nan")}])
def test_bad_options_raise(bad: dict[str, object]) -> None:
    sc, _ = _promotion_scenario()
    with pytest.raises(cq.OptionError):
        cq.Controller(sc, **bad)


def test_unknown_backend() -> None:
    sc, _ = _promotion_scenario()
    with pytest.raises(cq.OptionError, match="unknown backend"):
        cq.Controller(sc, backend="nope")
