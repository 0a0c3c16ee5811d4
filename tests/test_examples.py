"""The paper's Examples 1, 2, 3a, 3b and 4 run to the claims of Section IV."""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from cases import law_excess

import capswarm_qp as cq
from capswarm_qp.interfaces.report import Summary, summarize

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
NAMES = ["example_1", "example_2", "example_3a", "example_3b", "example_4"]


def run(name: str, backend: str = "pinv") -> tuple[cq.Scenario, cq.Result, Summary]:
    return _run(name, backend)


@cache
def _run(name: str, backend: str) -> tuple[cq.Scenario, cq.Result, Summary]:
    # cached across the tests of this module: one 60 s run per (example, backend)
    sc = cq.load_scenario(SCENARIOS / f"{name}.toml")
    res = cq.simulate(sc, backend=backend)
    return sc, res, summarize(res, sc)


@pytest.mark.parametrize("backend", ["pinv", "qp"])
@pytest.mark.parametrize("name", NAMES)
def test_example_meets_the_papers_claims(name: str, backend: str) -> None:
    sc, res, s = run(name, backend)
    assert res.n_steps == round(sc.duration / sc.dt)
    assert np.all(np.abs(s.final_V - s.final_Vd) <= 1e-3)
    speed = np.linalg.norm(res.velocities, axis=2)
    assert np.all(speed <= sc.max_speed * (1 + 1e-9))  # no unit above its own limit
    assert law_excess(res) <= 1e-6 * sc.max_speed.max()  # by the law, not the final clip
    assert s.min_unit_distance >= 0.25
    assert s.min_obstacle_clearance > 0.0  # never inside the cylinder
    assert np.all(np.isfinite(res.positions)) and np.all(np.isfinite(res.velocities))
    if backend == "qp":  # distance constraints on (the default): surface gaps >= d_safe
        from capswarm_qp.geometry.neighbours import min_pair_distance

        r = float(sc.radius.max())
        gap = min(min_pair_distance(p) for p in res.positions) - 2 * r
        clearance = s.min_obstacle_clearance - r
        assert gap >= sc.safety.d_safe and clearance >= sc.safety.d_safe
        assert res.diagnostics["fallbacks"].sum() == 0


@pytest.mark.parametrize("backend", ["pinv", "qp"])
@pytest.mark.parametrize("name", ["example_3a", "example_3b", "example_4"])
def test_units_leave_the_shadows(name: str, backend: str) -> None:
    sc, res, s = run(name, backend)
    assert s.line_of_sight
    # and they did start in a shadow, so the claim is not vacuous
    from capswarm_qp.geometry.shadows import line_of_sight

    assert not line_of_sight(res.positions[0], sc.objective_positions, sc.obstacles).all()


def test_example_3b_settles_later_but_converges() -> None:
    _, _, a = run("example_3a")
    _, res_b, b = run("example_3b")
    assert np.all(np.isfinite(b.settling_time))
    assert b.settling_time.max() > a.settling_time.max()
    # the tight limits make the correction work: more iterations and more capped steps
    assert b.iterations_mean > 2 * a.iterations_mean
    assert b.unconverged_steps > a.unconverged_steps


def test_example_2_fast_unit_never_needed() -> None:
    # With the pinv law, no unit of Example 1 ever reaches 1.0, so raising unit 1's limit
    # to 2.0 changes nothing: the two runs are identical (the paper: "V match exactly").
    _, r1, s1 = run("example_1")
    _, r2, _ = run("example_2")
    assert s1.max_speed_ratio.max() < 1.0
    np.testing.assert_array_equal(r1.positions, r2.positions)


def test_deterministic(example: Callable[[str], cq.Scenario]) -> None:
    sc = example("example_3a")
    a = cq.simulate(sc, duration=2.0)
    b = cq.simulate(sc, duration=2.0)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)


def test_ramp_feed_forward_tracks_a_moving_target(example: Callable[[str], cq.Scenario]) -> None:
    # Start exactly at V = Vd(0) and ramp Vd by 0.25 in 5 s: with dVd/dt in the task the
    # error stays at the Euler discretisation level; without it V lags by
    # rate / K (1 - exp(-K t)) (first-order closed form).
    from capswarm_qp.scenario.profile import DesiredProfile

    sc = example("example_1")
    V0, _ = cq.coverage(sc, sc.initial_positions)
    ramp = tuple(DesiredProfile(np.array([0.0, 5.0]), np.array([v, v + 0.25])) for v in V0)
    sc_r = sc.replace(desired_profiles=ramp)
    assert sc_r.desired_rate(1.0) == pytest.approx([0.05, 0.05])
    # the feed-forward claim is the paper's law's: no rate limit (a rate-limited start from
    # rest lags by the ramp-up, checked below)
    with_ff = cq.simulate(sc_r, duration=5.0, rate_limit=False)
    without = cq.simulate(sc_r, duration=5.0, feed_forward=False, rate_limit=False)
    limited = cq.simulate(sc_r, duration=5.0)
    lag = 0.05 / sc.controller.K * (1 - np.exp(-sc.controller.K * 5.0))
    assert np.abs(with_ff.coverage - with_ff.desired).max() < 0.01 * lag
    np.testing.assert_allclose(np.abs(without.coverage[-1] - without.desired[-1]), lag,
                               rtol=0.05)
    # with the rate limit the start ramps up at a_max: a lag of the order of
    # rate x (ramp-up time), still far below the lag without feed-forward
    assert np.abs(limited.coverage - limited.desired).max() < 0.05 * lag
