"""Unit dynamics: exact discretisations against closed forms, the braking barrier against
brute force, and distance rows that hold on the plant (formulations/plants.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.geometry.neighbours import min_pair_distance
from capswarm_qp.interfaces.cli import main
from capswarm_qp.sim.plants import make_plant
from capswarm_qp.step.plant_model import PlantModel, invert_staircase
from capswarm_qp.testing import dense_start, make_doc


def one_unit(dynamics: dict[str, object], a_max: float = 1.0) -> cq.Scenario:
    doc = make_doc(np.array([[0.0, 0.0, 1.0]]), np.array([[5.0, 5.0, 1.0]]), 0.5,
                   dynamics=dynamics, defaults={"max_acceleration": a_max})
    return cq.scenario_from_dict(doc)


def test_first_order_plant_is_exact() -> None:
    sc = one_unit({"model": "first_order", "tau": 0.3})
    plant = make_plant(None, sc, 0.01)
    v0, u = np.array([[0.4, -0.2, 0.1]]), np.array([[-0.5, 0.3, 0.0]])
    plant.reset(np.zeros((1, 3)), v0)
    for _ in range(137):
        plant.step(u)
    t, tau = 1.37, 0.3
    np.testing.assert_allclose(plant.velocities, u + (v0 - u) * np.exp(-t / tau), atol=1e-12)
    np.testing.assert_allclose(plant.positions, u * t + (v0 - u) * tau * (1 - np.exp(-t / tau)),
                               atol=1e-12)


def test_double_integrator_accelerates_at_its_limit() -> None:
    sc = one_unit({"model": "double_integrator"}, a_max=1.5)
    plant = make_plant(None, sc, 0.01)
    plant.reset(np.zeros((1, 3)))
    target = np.array([[10.0, 0.0, 0.0]])  # far above what one step can reach
    for _ in range(40):
        plant.step(target)
    np.testing.assert_allclose(plant.velocities, [[1.5 * 0.4, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(plant.positions, [[0.5 * 1.5 * 0.4**2, 0, 0]], atol=1e-12)
    near = plant.velocities + np.array([[0.01, 0.0, 0.0]])  # within a_max dt: reached
    plant.step(near)
    np.testing.assert_allclose(plant.velocities, near, atol=1e-15)


def test_staircase_inverse_equals_brute_force(rng: np.random.Generator) -> None:
    """w = S^-1(G) for the staircase S(w) = sum_i max(w - i q, 0) against a bisection of S
    summed term by term (S is increasing on w >= 0)."""
    q = rng.uniform(0.005, 0.2, 500)
    G = rng.uniform(0.0, 30.0, 500)
    w = invert_staircase(G, q)

    def S(x: float, qi: float) -> float:
        return float(np.maximum(x - qi * np.arange(int(x / qi) + 2), 0.0).sum())

    for gi, qi, wi in zip(G, q, w, strict=True):
        lo, hi = 0.0, 1.0
        while S(hi, qi) <= gi:
            hi *= 2.0
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if S(mid, qi) <= gi else (lo, mid)
        assert wi == pytest.approx(lo, rel=1e-12, abs=1e-12)
    assert np.all(invert_staircase(G, np.full(500, np.inf)) == G)


@pytest.mark.parametrize("kind", ["single_integrator", "double_integrator"])
def test_braking_barrier_is_the_exact_stopping_distance(kind: str) -> None:
    """A pair at the speed U*(g) that brakes as hard as its rate limit allows stops exactly
    after g (closed form vs a step-by-step simulation of the braking)."""
    dt, a = 0.01, 1.3
    model = PlantModel(kind, dt, np.array([a, a]), np.array([5.0, 5.0]))
    q = np.array([2 * a * dt])
    for g in (0.05, 0.3, 1.7):
        v_app = np.array([0.0])
        U = float(model.approach_limit(np.array([g]), v_app, q)[0])
        # simulate: this step at U, then the approach speed falls by q per step
        dist, v, w = 0.0, 0.0, U
        while w > 0.0:
            dist += dt * (w if kind == "single_integrator" else 0.5 * (v + w))
            v, w = w, w - q[0]
        dist += 0.0 if kind == "single_integrator" else 0.5 * dt * v  # last half-step
        assert dist == pytest.approx(g, rel=1e-9)


def head_on(kind: str) -> cq.Scenario:
    P = np.array([[-1.6, 0.0, 1.0], [1.6, 0.01, 1.0]])
    doc = make_doc(P, np.array([[0.0, 8.0, 1.0]]), 0.1, sim={"duration": 5.0},
                   dynamics={"model": kind, "tau": 0.2},
                   defaults={"max_acceleration": 1.0, "max_speed": 1.0})
    return cq.scenario_from_dict(doc)


def filtered_head_on(sc: cq.Scenario, plant_aware: bool) -> float:
    """The qp as a safety filter: the nominal command flies both units head-on at full
    speed (they start at 1 m/s toward each other); the smallest surface gap [m]."""
    plant = make_plant(None, sc, sc.dt)
    opts = {} if plant_aware else {"law": "paper"}  # today's rows: the ideal model
    ctrl = cq.Controller(sc, "qp", plant=plant.model() if plant_aware else None,
                         solver="dual-newton", **opts)
    plant.reset(sc.initial_positions, np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    ctrl.reset(plant.velocities)
    gaps = []
    for k in range(int(round(sc.duration / sc.dt))):
        q = plant.positions
        gaps.append(float(np.linalg.norm(q[0] - q[1])) - 2 * float(sc.radius.max()))
        prob = ctrl.build(q, k * sc.dt, plant.velocities)
        prob.J, prob.task = np.zeros_like(prob.J), np.zeros_like(prob.task)
        prob.u = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
        sol = ctrl.solve(prob)
        ctrl.accept(sol)
        plant.step(sol.qdot)
    return min(gaps)


@pytest.mark.parametrize("kind", ["double_integrator", "first_order"])
def test_head_on_holds_d_safe_on_the_plant(kind: str) -> None:
    sc = head_on(kind)
    today = filtered_head_on(sc, plant_aware=False)
    new = filtered_head_on(sc, plant_aware=True)
    assert today < sc.safety.d_safe - 0.01  # the paper's rows under this plant: too late
    assert new >= sc.safety.d_safe - 1e-9


@pytest.mark.parametrize("kind", ["double_integrator", "first_order"])
def test_dense_start_holds_d_safe_on_the_plant(kind: str) -> None:
    base = dense_start()
    sc = cq.scenario_from_dict({**base.to_dict(), "dynamics": {"model": kind, "tau": 0.2},
                                "defaults": {"max_acceleration": 1.0}})
    res = cq.simulate(sc, "qp", solver="dual-newton")
    r = float(sc.radius.max())
    gaps = np.array([min_pair_distance(p) for p in res.positions]) - 2 * r
    obstacle = res.obstacle_clearance(sc.obstacles) - r
    assert gaps.min() >= sc.safety.d_safe - 1e-9 and obstacle.min() >= sc.safety.d_safe - 1e-9
    assert res.diagnostics["fallbacks"].sum() == 0
    assert res.plant_velocities is not None and res.meta["plant"] == kind


def test_double_integrator_run_never_exceeds_its_acceleration() -> None:
    sc = cq.random_scenario(20, 4, 2, seed=0, dynamics={"model": "double_integrator"})
    for backend in ("pinv", "qp"):
        res = cq.simulate(sc, backend, duration=3.0)
        assert res.plant_velocities is not None
        acc = np.linalg.norm(np.diff(res.plant_velocities, axis=0), axis=2) / sc.dt
        assert acc.max() <= sc.max_acceleration.max() * (1 + 1e-9)
        # the commands are within the plant's reach, so it follows them exactly
        np.testing.assert_allclose(res.plant_velocities[1:], res.velocities, atol=1e-12)


def test_barrier_settings_are_checked() -> None:
    base = head_on("double_integrator")
    sc = base.replace(safety=base.safety.updated(detection=0.6))
    with pytest.raises(cq.ScenarioError, match="safety.detection: 0.6 m is too short"):
        cq.Controller(sc, "qp", plant=make_plant(None, sc, sc.dt).model())
    with pytest.warns(cq.CapswarmWarning, match="gamma dt = 2 > 1"):
        ideal = cq.scenario_from_dict(make_doc(
            np.array([[0.0, 0.0, 1.0]]), np.array([[2.0, 0.0, 1.0]]), 0.5,
            controller={"law": "paper"}, safety={"gamma": 200.0}))
    with pytest.raises(cq.ScenarioError, match="safety.gamma"):
        cq.Controller(ideal, "qp")
    cq.Controller(ideal, "pinv")  # the fields have no barrier: nothing to refuse
    cq.Controller(ideal, "qp", distance_constraints=False)


def test_command_line_refuses_a_dt_that_breaks_the_barrier(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the file is consistent at its own dt (gamma dt = 0.05); --dt 0.5 makes gamma dt = 2.5
    path = tmp_path / "s.toml"
    path.write_text('[controller]\nlaw = "paper"\n[safety]\ngamma = 5.0\n'
                    '[[units]]\nposition = [0.0, 0.0, 1.0]\n'
                    '[[units]]\nposition = [3.0, 0.0, 1.0]\n'
                    '[[objectives]]\nposition = [1.5, 2.0, 1.0]\ndesired = 0.5\n')
    out = tmp_path / "out"
    for dt, code, text in (("0.5", 2, "safety.gamma: gamma dt = 2.5 > 1"),
                           ("0.1", 0, "result written")):
        got = main(["run", str(path), "--backend", "qp", "--dt", dt, "--duration", "1",
                    "--out", str(out), "--no-progress", "--no-figures"])
        captured = capsys.readouterr()
        assert got == code and text in captured.err + captured.out
        assert "Traceback" not in captured.err
        assert out.exists() == (code == 0)  # nothing written when refused


@pytest.mark.parametrize(("dynamics", "key", "message"), [
    ({"model": "rocket"}, "dynamics.model", "unknown value 'rocket'"),
    ({"tau": 0.0}, "dynamics.tau", "> 0"),
    ({"mass": 1.0}, "dynamics.mass", "unknown key"),
])
def test_bad_dynamics_tables(dynamics: dict[str, object], key: str, message: str) -> None:
    with pytest.raises(cq.ScenarioError) as info:
        one_unit(dynamics)
    assert info.value.key == key and message in str(info.value)
