"""The live loop's period (issue 23, item 5): ``Controller.run_step(..., dt=)`` and
``Controller.retime``: every command within a_max dt_k of the previous one for a period
that varies step by step, a retimed controller against a fresh one built for the new
period, and bad periods refused with the key named."""

from __future__ import annotations

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.errors import OptionError, ScenarioError
from capswarm_qp.sim.controller import Controller


def _scene() -> cq.Scenario:
    return cq.load_scenario("scenarios/example_3a.toml")


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_varying_period_keeps_each_command_within_its_rate_ball(
        backend: str, rng: np.random.Generator) -> None:
    sc = _scene()
    ctrl = Controller(sc, backend)  # built for the scenario's dt = 0.01 s
    q, t, previous = sc.initial_positions.copy(), 0.0, np.zeros((sc.n_units, 3))
    bound = 0
    for _ in range(200):
        dt = float(rng.uniform(0.002, 0.03))
        _, sol = ctrl.run_step(q, t, dt=dt)
        step = np.linalg.norm(sol.qdot - previous, axis=1)
        assert np.all(step <= sc.max_acceleration * dt * (1 + 1e-9) + 1e-12)
        bound += int(np.any(step >= 0.999 * sc.max_acceleration * dt))
        previous, q, t = sol.qdot, q + dt * sol.qdot, t + dt
    assert ctrl.dt == dt
    assert bound >= 20  # the rate limit binds (the ramp from rest): the check is live


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_retimed_controller_commands_what_one_built_for_the_period_does(
        backend: str) -> None:
    sc = _scene()
    live = Controller(sc, backend)
    q = sc.initial_positions.copy()
    for k in range(30):
        _, sol = live.run_step(q, 0.01 * k)
        q = q + 0.01 * sol.qdot
    fresh = Controller(sc, backend, dt=0.025)
    fresh.reset(live.reference)
    live.retime(0.025)
    for k in range(30, 60):
        t = 0.3 + 0.025 * (k - 30)
        _, a = live.run_step(q, t)
        _, b = fresh.run_step(q, t)
        # 1e-9: the nearest command's Newton iterations start from different warm starts
        # (the live controller's previous step; none for the fresh one)
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-9)
        q = q + 0.025 * a.qdot
    assert float(np.abs(a.qdot).max()) > 0.0


@pytest.mark.parametrize("bad", [0.0, -0.01, float("nan"), "0.01", True])
def test_a_bad_period_is_refused_by_name(bad: object) -> None:
    sc = _scene()
    ctrl = Controller(sc, "pinv")
    with pytest.raises(OptionError, match="dt"):
        ctrl.run_step(sc.initial_positions, 0.0, dt=bad)  # type: ignore[arg-type]
    assert ctrl.dt == 0.01


def test_a_period_the_distance_rows_cannot_hold_is_refused_and_nothing_changes() -> None:
    sc = _scene()
    ctrl = Controller(sc, "qp", law="paper")  # no rate limit: the rows are first order
    with pytest.raises(ScenarioError, match=r"safety\.(gamma|detection)"):
        ctrl.retime(0.3)  # gamma dt = 1.5: a pair could cross d_safe in one step
    assert ctrl.dt == 0.01 and ctrl.builder.dt == 0.01 and ctrl.plant.dt == 0.01
    _, sol = ctrl.run_step(sc.initial_positions, 0.0)  # still steps at its own period
    assert np.isfinite(sol.qdot).all()
